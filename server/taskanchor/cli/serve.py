"""`taskanchor serve`: the policy server (HTTP + WebSocket on one port, gRPC on another).

Every flag can also come from the environment: `--http-port` from TASKANCHOR_HTTP_PORT and so on
(the flag wins). API keys add up: each `--api-key` plus the comma-separated TASKANCHOR_API_KEY.
"""

from __future__ import annotations

import argparse
import logging
import os
from typing import Any

from taskanchor.serving import (
    ApiKeys,
    BatchingConfig,
    ModelConfig,
    ServerConfig,
    SessionLimits,
    serve,
)
from taskanchor.serving.auth import ENV_VAR as API_KEY_ENV

LOG_LEVELS = ("debug", "info", "warning", "error")
MB = 2**20


def _env_name(flag: str) -> str:
    return "TASKANCHOR_" + flag.lstrip("-").upper().replace("-", "_")


def _option(parser: argparse.ArgumentParser, flag: str, default: Any, help: str, **kw: Any) -> None:
    """A flag whose default comes from its environment variable when that is set."""
    env = _env_name(flag)
    # argparse converts a string default with `type`, so the variable is checked like the flag.
    default = os.environ.get(env, default)
    parser.add_argument(
        flag, default=default, help=f"{help} (env {env}; default %(default)s)", **kw
    )


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the policy server",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _option(
        parser,
        "--checkpoint",
        "default",
        "a shipped checkpoint's name ('default', the multi-task policy, or 'lift-three-times'), "
        "a checkpoint folder, or a policy set's folder (one checkpoint per instruction: "
        "taskanchor policy-set)",
    )
    _option(
        parser,
        "--policy",
        None,
        "instead of a checkpoint, your own VLA: 'module:factory' returning a backbone "
        "(docs/bring-your-own-vla.md)",
    )
    _option(parser, "--host", "0.0.0.0", "address to listen on")
    _option(parser, "--http-port", 8000, "HTTP and WebSocket (/openpi) port", type=int)
    _option(parser, "--grpc-port", 50051, "gRPC port", type=int)
    parser.add_argument("--no-grpc", action="store_true", help="serve HTTP and WebSocket only")
    parser.add_argument(
        "--api-key",
        action="append",
        default=[],
        metavar="KEY",
        help=f"require 'Authorization: Bearer KEY' (repeatable; also env {API_KEY_ENV}, "
        "comma-separated); a session answers only to the key that created it",
    )
    _option(
        parser, "--max-batch-size", 16, "most act calls of different sessions per forward", type=int
    )
    _option(
        parser,
        "--max-wait-ms",
        2.0,
        "how long a call waits for other sessions expected within it",
        type=float,
    )
    _option(
        parser,
        "--company-wait-ms",
        20.0,
        "how long a batch waits at most for sessions whose clients act back to back",
        type=float,
    )
    _option(parser, "--session-ttl-s", 900.0, "evict a session idle this long", type=float)
    _option(
        parser,
        "--max-sessions",
        1024,
        "most open sessions (the least recently used inactive one evicted)",
        type=int,
    )
    _option(
        parser,
        "--max-sessions-per-key",
        None,
        "most open sessions of one API key (of all callers together without keys); making room "
        "evicts only the caller's own sessions (unset: no quota)",
        type=int,
    )
    _option(
        parser,
        "--session-active-s",
        60.0,
        "a session used this recently is active: never evicted to make room, the new session or "
        "step is refused (429 / 507) instead",
        type=float,
    )
    _option(
        parser, "--memory-budget-mb", 2048.0, "most session memory in all (LRU evicted)", type=float
    )
    _option(parser, "--max-request-mb", 16.0, "largest request body or message", type=float)
    _option(
        parser,
        "--session-store",
        "memory",
        "where sessions live: memory (this process) or redis://HOST:PORT/DB (shared by replicas)",
    )
    _option(
        parser,
        "--snapshot-every",
        32,
        "with Redis: write a session's whole memory every this many steps, its new frame else",
        type=int,
    )
    _option(
        parser,
        "--memory-path",
        "serving",
        "adapter memory: constant-size running sums, or the paper's full memory bank",
        choices=("serving", "reference"),
    )
    _option(
        parser,
        "--precision",
        "fp32",
        "inference precision: bf16 where the device has bfloat16 units, int8 on the CPU "
        "(benchmarks/results/precision.md)",
        choices=("fp32", "bf16", "int8"),
    )
    _option(parser, "--device", "auto", "torch device: auto (cuda if available), cpu, cuda:0, ...")
    _option(parser, "--threads", None, "torch CPU threads (unset: torch's choice)", type=int)
    _option(parser, "--shutdown-grace-s", 10.0, "time in-flight calls get on SIGTERM", type=float)
    _option(parser, "--log-level", "info", "log verbosity", choices=LOG_LEVELS)
    parser.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    return ServerConfig(
        host=args.host,
        http_port=args.http_port,
        grpc_port=None if args.no_grpc else args.grpc_port,
        max_request_bytes=int(args.max_request_mb * MB),
        shutdown_grace_s=args.shutdown_grace_s,
        model=ModelConfig(
            checkpoint=args.checkpoint,
            memory_path=args.memory_path,
            device=args.device,
            threads=args.threads,
            policy=args.policy,
            precision=args.precision,
        ),
        batching=BatchingConfig(
            max_batch_size=args.max_batch_size,
            max_wait_ms=args.max_wait_ms,
            company_wait_ms=args.company_wait_ms,
        ),
        sessions=SessionLimits(
            idle_ttl_s=args.session_ttl_s,
            max_sessions=args.max_sessions,
            memory_budget_bytes=int(args.memory_budget_mb * MB),
            max_sessions_per_key=args.max_sessions_per_key,
            active_window_s=args.session_active_s,
        ),
        session_store=args.session_store,
        snapshot_every=args.snapshot_every,
    )


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        config = config_from_args(args)
    except ValueError as error:
        logging.getLogger("taskanchor.serve").error("invalid configuration: %s", error)
        return 2
    return serve(config, ApiKeys.from_flags_and_env(args.api_key, os.environ))
