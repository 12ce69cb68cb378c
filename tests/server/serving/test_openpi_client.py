"""The unmodified `openpi-client` from PyPI drives a MuJoCo episode over /openpi.

openpi-client pins numpy<2, so it lives in a venv of its own, made by this test and cached
between runs. A bridge process there holds a `WebsocketClientPolicy` and answers each observation
the test sends it over stdin with what `infer` returned (length-prefixed msgpack frames); the
simulator runs here.
"""

from __future__ import annotations

import struct
import subprocess
import venv
from pathlib import Path

import numpy as np
import pytest

from taskanchor.serving import ModelConfig, checkpoint_loader
from taskanchor_client import codec

OPENPI_CLIENT = "openpi-client==0.1.2"
# openpi-client 0.1.2 imports typing_extensions without declaring it as a dependency.
UNDECLARED = "typing-extensions"
SEED = 99

BRIDGE = """
import struct, sys
from openpi_client import msgpack_numpy
from openpi_client.websocket_client_policy import WebsocketClientPolicy

def send(value):
    data = msgpack_numpy.packb(value)
    sys.stdout.buffer.write(struct.pack(">I", len(data)) + data)
    sys.stdout.buffer.flush()

policy = WebsocketClientPolicy(sys.argv[1])
send(policy.get_server_metadata())
while header := sys.stdin.buffer.read(4):
    observation = msgpack_numpy.unpackb(sys.stdin.buffer.read(struct.unpack(">I", header)[0]))
    try:
        send({"reply": policy.infer(observation)})
    except RuntimeError as error:  # what openpi raises for the server's text frames
        send({"error": str(error)})
"""


@pytest.fixture(scope="session")
def openpi_python(pytestconfig, tmp_path_factory) -> Path:
    """A venv with the PyPI openpi-client, made once and kept in the pytest cache (in a temporary
    folder when the cache is off)."""
    cache = getattr(pytestconfig, "cache", None)
    root = (
        Path(cache.mkdir("openpi-client-venv"))
        if cache is not None
        else tmp_path_factory.mktemp("openpi-client-venv")
    )
    requirements = [OPENPI_CLIENT, UNDECLARED]
    python, done = root / "bin" / "python", root / ("+".join(requirements) + ".installed")
    if not done.exists():
        venv.EnvBuilder(clear=True, with_pip=True).create(root)
        pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        subprocess.run(
            [*pip, *requirements],
            check=True,
            timeout=300,
        )
        done.touch()
    return python


class Bridge:
    def __init__(self, python: Path, script: Path, url: str) -> None:
        self.process = subprocess.Popen(
            [str(python), str(script), url], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        self.metadata = self._read()

    def infer(self, observation: dict) -> dict:
        data = codec.packb(observation)
        self.process.stdin.write(struct.pack(">I", len(data)) + data)
        self.process.stdin.flush()
        return self._read()

    def _read(self) -> dict:
        header = self.process.stdout.read(4)
        assert len(header) == 4, "the openpi bridge died"
        return codec.unpackb(self.process.stdout.read(struct.unpack(">I", header)[0]))

    def close(self) -> int:
        self.process.stdin.close()
        return self.process.wait(30)


def test_openpi_client_completes_an_episode(
    openpi_python, tmp_path, start_server, suite_checkpoint, suite_reference, run_sim_episode
):
    script = tmp_path / "bridge.py"
    script.write_text(BRIDGE)
    loader = checkpoint_loader(
        ModelConfig(checkpoint=str(suite_checkpoint), device="cpu", threads=1)
    )
    with start_server(loader=loader) as server:
        bridge = Bridge(openpi_python, script, server.http_url.replace("http", "ws") + "/openpi")
        try:
            assert bridge.metadata["cameras"][0]["name"] == "main"
            execution = bridge.metadata["execution_horizon"]

            def act(step, observation, instruction):
                frame = {
                    "observation/image": observation["images"]["main"],
                    "observation/wrist_image": observation["images"]["wrist"],
                    "observation/state": observation["state"],
                    "prompt": instruction,
                    "seed": SEED,
                }
                answer = bridge.infer(frame)
                assert "reply" in answer, answer
                assert answer["reply"]["step"] == step
                return answer["reply"]

            instruction, observations, replies = run_sim_episode(act, execution_horizon=execution)
            # openpi's own client starts the next episode with the documented message.
            assert bridge.infer({"endpoint": "reset"}) == {"reply": {"reset": True}}
            again = act(0, observations[0], instruction)
        finally:
            assert bridge.close() == 0
    assert len(replies) >= 20
    expected = suite_reference(instruction, SEED, observations)
    for reply, output in zip(replies, expected, strict=True):
        np.testing.assert_allclose(reply["actions"], output.actions, atol=1e-5)
        assert reply["coordinate"] == pytest.approx(output.coordinate, abs=1e-5)
        assert reply["server_timing"]["infer_ms"] > 0
    np.testing.assert_array_equal(again["actions"], replies[0]["actions"])


def test_openpi_client_sees_server_errors(openpi_python, tmp_path, live):
    script = tmp_path / "bridge.py"
    script.write_text(BRIDGE)
    bridge = Bridge(openpi_python, script, live.http_url.replace("http", "ws") + "/openpi")
    try:
        answer = bridge.infer({"observation/image": np.zeros((96, 96, 3), np.uint8), "prompt": "x"})
    finally:
        bridge.close()
    assert "invalid_observation" in answer["error"] and "observation/wrist_image" in answer["error"]
