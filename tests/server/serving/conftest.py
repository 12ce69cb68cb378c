"""A live server in a background thread (its own event loop, free ports), the in-process
reference policy, and observation helpers shared by the serving tests."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
import torch
from support.server_process import free_port, wait_until_ready
from support.tiny_policy import save_tiny_checkpoint

from taskanchor.backbone import BackboneConfig
from taskanchor.backbone.tokenizer import vocabulary_of
from taskanchor.policy import (
    Policy,
    PolicyInput,
    PolicyOutput,
    Variant,
    build_policy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    small_adapter_config,
)
from taskanchor.serving import (
    ApiKeys,
    ModelConfig,
    PolicyServer,
    ServerConfig,
    checkpoint_loader,
    step_noise_seed,
)
from taskanchor.serving.service import PolicyLoader
from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2, policy_pb2_grpc

torch.set_num_threads(1)  # two threads on this shared machine are far slower than one

MSGPACK = {"content-type": "application/msgpack"}
JSON = {"content-type": "application/json"}
INSTRUCTION = "put the block back where it was"


@dataclass
class LiveServer:
    instruction = INSTRUCTION  # of the sessions `create` opens

    server: PolicyServer
    loop: asyncio.AbstractEventLoop
    http_url: str
    grpc_target: str
    _channels: list[grpc.Channel] = field(default_factory=list)
    _clients: list[httpx.Client] = field(default_factory=list)

    @property
    def client(self) -> httpx.Client:
        """One HTTP client for the server's lifetime (a new client costs a TLS context)."""
        if not self._clients:
            self._clients.append(self.http())
        return self._clients[0]

    def http(self, **headers: str) -> httpx.Client:
        client = httpx.Client(base_url=self.http_url, headers=headers, timeout=30.0)
        self._clients.append(client)
        return client

    def stub(self) -> policy_pb2_grpc.PolicyServiceStub:
        channel = grpc.insecure_channel(self.grpc_target)
        self._channels.append(channel)
        return policy_pb2_grpc.PolicyServiceStub(channel)

    def metrics(self) -> str:
        return self.client.get("/metrics").text

    def batch_counts(self) -> tuple[float, float]:
        """(forwards in all, forwards of a single call) from the batch-size histogram."""
        total = single = 0.0
        for line in self.metrics().splitlines():
            if line.startswith("taskanchor_batch_size_count"):
                total = float(line.split()[-1])
            if line.startswith('taskanchor_batch_size_bucket{le="1.0"}'):
                single = float(line.split()[-1])
        return total, single

    @staticmethod
    def create(client: httpx.Client, seed: int, instruction: str = INSTRUCTION) -> str:
        body = codec.packb({"instruction": instruction, "seed": seed})
        reply = client.post("/v1/sessions", content=body, headers=MSGPACK)
        assert reply.status_code == 201, reply.text
        return codec.unpackb(reply.content)["session_id"]

    @staticmethod
    def act(
        client: httpx.Client, session_id: str, step: int, observation: dict[str, Any]
    ) -> httpx.Response:
        body = codec.packb({"step": step, "observation": observation})
        return client.post(f"/v1/sessions/{session_id}/act", content=body, headers=MSGPACK)

    @staticmethod
    def session(client: httpx.Client, session_id: str) -> dict[str, Any]:
        reply = client.get(f"/v1/sessions/{session_id}")
        assert reply.status_code == 200, reply.text
        return reply.json()

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.client.get("/readyz").status_code != 200:
            if time.monotonic() > deadline:
                raise TimeoutError("the server did not get ready")
            time.sleep(0.02)


@contextlib.contextmanager
def run_server(
    loader: PolicyLoader | None = None,
    api_keys: ApiKeys | None = None,
    wait_ready: bool = True,
    **overrides: Any,
) -> Iterator[LiveServer]:
    """A `PolicyServer` on 127.0.0.1, ports chosen by the OS, stopped on exit."""
    model = ModelConfig(device="cpu", threads=1)
    fields: dict[str, Any] = dict(
        host="127.0.0.1", http_port=0, grpc_port=0, shutdown_grace_s=1.0, model=model
    )
    config = ServerConfig(**{**fields, **overrides})
    server = PolicyServer(config, loader or checkpoint_loader(model), api_keys or ApiKeys())
    loop = asyncio.new_event_loop()
    started = threading.Event()
    stop = asyncio.Event()
    failure: list[BaseException] = []

    async def main() -> None:
        try:
            await server.start()
        except BaseException as error:
            failure.append(error)
            raise
        finally:
            started.set()
        await stop.wait()
        await server.stop()

    thread = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    thread.start()
    started.wait(30)
    if failure:
        raise failure[0]
    live = LiveServer(
        server, loop, f"http://127.0.0.1:{server.http_port}", f"127.0.0.1:{server.grpc_port}"
    )
    try:
        if wait_ready:
            live.wait_ready()
        yield live
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(30)
        loop.close()
        for channel in live._channels:
            channel.close()
        for client in live._clients:
            client.close()


@pytest.fixture(scope="session")
def start_server() -> Callable[..., contextlib.AbstractContextManager[LiveServer]]:
    """start_server(**overrides): a context manager running a server of its own."""
    return run_server


@pytest.fixture(scope="module")
def live() -> Iterator[LiveServer]:
    with run_server() as server:
        yield server


@pytest.fixture(scope="session")
def reference_policy() -> Policy:
    """The same default policy as the servers load, in this process."""
    return load_policy("default", device="cpu")


def make_observation(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "images": {
            name: rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for name in ("main", "wrist")
        },
        "state": rng.standard_normal(5).astype(np.float32),
    }


def observation_to_proto(observation: dict[str, Any]) -> policy_pb2.Observation:
    return policy_pb2.Observation(
        images={k: codec.array_to_tensor(v) for k, v in observation["images"].items()},
        state=codec.array_to_tensor(np.asarray(observation["state"])),
    )


def reference_episode(
    policy: Policy, instruction: str, seed: int, observations: Sequence[dict[str, Any]]
) -> list[PolicyOutput]:
    """One session's steps, alone and unbatched, in this process."""
    memory, outputs = policy.new_memory(), []
    for step, observation in enumerate(observations):
        (output,) = policy.act_batch(
            [
                PolicyInput(
                    images=observation["images"],
                    state=observation["state"],
                    instruction=instruction,
                    memory=memory,
                    noise_seed=step_noise_seed(seed, step),
                )
            ]
        )
        memory = output.memory
        outputs.append(output)
    return outputs


@pytest.fixture
def random_observation() -> Callable[[np.random.Generator], dict[str, Any]]:
    return make_observation


@pytest.fixture
def to_proto() -> Callable[[dict[str, Any]], policy_pb2.Observation]:
    return observation_to_proto


@pytest.fixture
def reference(reference_policy: Policy) -> Callable[..., list[PolicyOutput]]:
    """reference(instruction, seed, observations): one session's outputs, alone, in-process."""

    def run(instruction: str, seed: int, observations: Sequence[dict[str, Any]]):
        return reference_episode(reference_policy, instruction, seed, observations)

    return run


class SlowPolicy:
    """The default policy, each forward delayed (or held until `release` is set): makes
    overlapping calls certain."""

    def __init__(self, policy: Policy, delay_s: float, release: threading.Event | None) -> None:
        self.policy = policy
        self.metadata = policy.metadata
        self.delay_s = delay_s
        self.release = release
        self.forwards = 0

    def new_memory(self) -> Any:
        return self.policy.new_memory()

    def memory_nbytes(self, memory: Any) -> int:
        return self.policy.memory_nbytes(memory)

    def check_instruction(self, instruction: str) -> None:
        self.policy.check_instruction(instruction)

    def act_batch(self, inputs: Sequence[PolicyInput]) -> list[PolicyOutput]:
        self.forwards += 1
        if self.release is None:
            time.sleep(self.delay_s)
        else:
            self.release.wait(self.delay_s)
        return self.policy.act_batch(inputs)

    def warmup(self) -> None:
        self.policy.warmup()


class SlowLoader:
    """Loads the default policy wrapped in `SlowPolicy`; keeps it for the test to inspect.
    With `release`, each forward waits for it (at most `delay_s`) instead of sleeping."""

    def __init__(self, delay_s: float, release: threading.Event | None = None) -> None:
        self.delay_s = delay_s
        self.release = release
        self.policy: SlowPolicy | None = None

    def __call__(self) -> SlowPolicy:
        policy = load_policy("default", device="cpu")
        self.policy = SlowPolicy(policy, self.delay_s, self.release)
        return self.policy


@pytest.fixture
def slow_loader() -> type[SlowLoader]:
    """slow_loader(delay_s, release=None): a loader whose policy waits before each forward."""
    return SlowLoader


# ---- a server in a process of its own, as `taskanchor serve` runs it ---------------------------

VENV_BIN = Path(sys.executable).parent


@dataclass
class ServeProcess:
    process: subprocess.Popen
    http_url: str
    grpc_target: str
    log: Path

    def stop(self) -> int:
        """SIGTERM, as docker stop sends it; the exit status."""
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(30)

    def output(self) -> str:
        return self.log.read_text()


@contextlib.contextmanager
def serve_process(
    argv: Sequence[str], tmp_path: Path, env: dict[str, str] | None = None
) -> Iterator[ServeProcess]:
    """Run `argv` with `env` and the venv first on PATH; ready once /readyz answers 200. The HTTP
    and gRPC ports are free ones, passed as TASKANCHOR_HTTP_PORT / TASKANCHOR_GRPC_PORT, and
    torch gets one thread (TASKANCHOR_THREADS)."""
    http_port, grpc_port = free_port(), free_port()
    environ = {
        **os.environ,
        **(env or {}),
        "PATH": f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        "TASKANCHOR_HTTP_PORT": str(http_port),
        "TASKANCHOR_GRPC_PORT": str(grpc_port),
        "TASKANCHOR_THREADS": "1",
    }
    log = tmp_path / "serve.log"
    with log.open("w") as sink:
        process = subprocess.Popen(list(argv), env=environ, stdout=sink, stderr=subprocess.STDOUT)
    served = ServeProcess(process, f"http://127.0.0.1:{http_port}", f"127.0.0.1:{grpc_port}", log)
    try:
        wait_until_ready(process, served.http_url, served.log)
        yield served
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(30)


@pytest.fixture
def spawn_server(tmp_path: Path) -> Callable[..., contextlib.AbstractContextManager[ServeProcess]]:
    """spawn_server(argv, env=None): a context manager running `argv` as the server."""
    return lambda argv, env=None: serve_process(argv, tmp_path, env)


# ---- an episode of the simulated suite ---------------------------------------------------------

SIM_TASK = "taskanchor/PutBackBlock-v0"


def sim_episode(
    act: Callable[[int, dict[str, Any], str], dict[str, Any]],
    env_seed: int = 0,
    execution_horizon: int = 10,
) -> tuple[str, list[dict[str, Any]], list[dict[str, Any]]]:
    """One MuJoCo episode: every `execution_horizon` env steps, act(step, observation,
    instruction) -> {"actions", "coordinate", ...}; its first actions are executed, clipped to
    the action space. Returns the instruction, the observations sent and the replies."""
    import gymnasium

    import taskanchor_sim  # noqa: F401  (registers the tasks)

    env = gymnasium.make(SIM_TASK)
    try:
        obs, _ = env.reset(seed=env_seed)
        instruction = env.unwrapped.instruction
        low, high = env.action_space.low, env.action_space.high
        observations, replies, done = [], [], False
        while not done:
            observation = {
                "images": {name: np.array(image) for name, image in obs["images"].items()},
                "state": np.array(obs["state"], dtype=np.float32),
            }
            reply = act(len(replies), observation, instruction)
            observations.append(observation)
            replies.append(reply)
            for action in np.asarray(reply["actions"])[:execution_horizon]:
                obs, _, terminated, truncated, _ = env.step(np.clip(action, low, high))
                if terminated or truncated:
                    done = True
                    break
        return instruction, observations, replies
    finally:
        env.close()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """support.tiny_policy's checkpoint: the policy at toy size, random weights."""
    return save_tiny_checkpoint(tmp_path_factory.mktemp("tiny-checkpoint"))


@pytest.fixture(scope="session")
def suite_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A checkpoint of the default architecture whose tokenizer knows the suite's words, as a
    trained one does (random weights): the suite's instructions fit its prompt length."""
    from taskanchor_sim.tasks import TASKS

    instructions = [spec.instruction for spec in TASKS.values()]
    torch.manual_seed(0)
    backbone = BackboneConfig(vocabulary=vocabulary_of(instructions))
    policy = build_policy(
        Variant.TASKANCHOR,
        backbone,
        small_adapter_config(backbone),
        instructions=instructions,
        trained=False,
        description="test checkpoint: random weights, the suite's vocabulary",
    )
    directory = tmp_path_factory.mktemp("suite-checkpoint")
    save_checkpoint(policy, directory)
    return directory


@pytest.fixture(scope="session")
def suite_reference(suite_checkpoint: Path) -> Callable[..., list[PolicyOutput]]:
    """Like `reference`, for the policy of `suite_checkpoint`."""
    policy = load_checkpoint(suite_checkpoint, device="cpu")

    def run(instruction: str, seed: int, observations: Sequence[dict[str, Any]]):
        return reference_episode(policy, instruction, seed, observations)

    return run


@pytest.fixture
def run_sim_episode() -> Callable[..., tuple[str, list[dict[str, Any]], list[dict[str, Any]]]]:
    return sim_episode
