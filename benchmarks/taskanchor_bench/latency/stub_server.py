"""The real server with the model taken out: what the server's own code costs per call.

`PolicyServer` (HTTP, WebSocket and gRPC frontends, the `PolicyService`, the micro-batcher,
the session store, metrics) exactly as `taskanchor serve` builds it, around `StubPolicy`: the
default policy's metadata and an `act_batch` that answers zeros at once. Against it, the
difference between a round trip and the in-process call is the server's code alone, without
the model's time between request and reply.

    python -m taskanchor_bench.latency.stub_server --http-port 8200 --grpc-port 50251
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from collections.abc import Sequence

import numpy as np

from taskanchor.policy import PolicyInput, PolicyMetadata, PolicyOutput, load_policy
from taskanchor.serving import ApiKeys, BatchingConfig, ModelConfig, PolicyServer, ServerConfig

_STAGES = ("encode", "adapter", "action_head")


class StubPolicy:
    """The `Policy` interface with the default policy's metadata and no computation."""

    def __init__(self, metadata: PolicyMetadata) -> None:
        self.metadata = metadata
        self._actions = np.zeros((metadata.prediction_horizon, metadata.action_dim), np.float32)

    @classmethod
    def of_default_policy(cls) -> StubPolicy:
        return cls(load_policy("default").metadata)

    def new_memory(self) -> None:
        return None

    def memory_nbytes(self, memory: object) -> int:
        return 0

    def check_instruction(self, instruction: str) -> None:
        return None

    def warmup(self) -> None:
        return None

    def act_batch(self, inputs: Sequence[PolicyInput]) -> list[PolicyOutput]:
        return [
            PolicyOutput(
                actions=self._actions.copy(),
                coordinate=0.5,
                memory=None,
                memory_frames=0,
                timing_ms=dict.fromkeys(_STAGES, 0.0),
            )
            for _ in inputs
        ]


async def serve(config: ServerConfig) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    await PolicyServer(config, StubPolicy.of_default_policy, ApiKeys()).run(stop)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--http-port", type=int, required=True)
    parser.add_argument("--grpc-port", type=int, required=True)
    parser.add_argument("--max-batch-size", type=int, default=16)
    parser.add_argument("--max-wait-ms", type=float, default=2.0)
    args = parser.parse_args(argv)
    config = ServerConfig(
        host=args.host,
        http_port=args.http_port,
        grpc_port=args.grpc_port,
        shutdown_grace_s=1.0,
        model=ModelConfig(device="cpu"),
        batching=BatchingConfig(args.max_batch_size, args.max_wait_ms),
    )
    asyncio.run(serve(config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
