"""`taskanchor serve`: flags, their environment variables and defaults, configuration errors."""

from __future__ import annotations

import os

import pytest

from taskanchor.cli import build_parser, main
from taskanchor.cli.serve import config_from_args
from taskanchor.serving import ServerConfig


@pytest.fixture(autouse=True)
def clean_environment(monkeypatch):
    """Defaults as documented, whatever TASKANCHOR_* variables the shell has."""
    for name in list(os.environ):
        if name.startswith("TASKANCHOR_"):
            monkeypatch.delenv(name)


def _config(*argv: str) -> ServerConfig:
    return config_from_args(build_parser().parse_args(["serve", *argv]))


def test_defaults_serve_the_shipped_policy_on_the_documented_ports():
    config = _config()
    assert (config.host, config.http_port, config.grpc_port) == ("0.0.0.0", 8000, 50051)
    assert config.model.checkpoint == "default"
    assert config.model.memory_path == "serving" and config.model.device == "auto"
    assert config.batching.max_batch_size == 16 and config.batching.max_wait_ms == 2.0
    assert config.max_request_bytes == 16 * 2**20
    assert config.sessions.max_sessions_per_key is None  # no quota unless asked for
    assert config.sessions.active_window_s == 60.0
    assert build_parser().parse_args(["serve"]).api_key == []


def test_flags_set_every_limit():
    config = _config(
        "--checkpoint", "/ckpt", "--host", "127.0.0.1", "--http-port", "1", "--grpc-port", "2",
        "--max-batch-size", "4", "--max-wait-ms", "7.5", "--session-ttl-s", "30",
        "--max-sessions", "9", "--memory-budget-mb", "1.5", "--max-request-mb", "2",
        "--memory-path", "reference", "--device", "cpu", "--threads", "3",
        "--max-sessions-per-key", "4", "--session-active-s", "5",
    )  # fmt: skip
    assert (config.host, config.http_port, config.grpc_port) == ("127.0.0.1", 1, 2)
    assert (config.model.checkpoint, config.model.memory_path) == ("/ckpt", "reference")
    assert (config.model.device, config.model.threads) == ("cpu", 3)
    assert (config.batching.max_batch_size, config.batching.max_wait_ms) == (4, 7.5)
    assert (config.sessions.idle_ttl_s, config.sessions.max_sessions) == (30, 9)
    assert config.sessions.memory_budget_bytes == int(1.5 * 2**20)
    assert (config.sessions.max_sessions_per_key, config.sessions.active_window_s) == (4, 5)
    assert config.max_request_bytes == 2 * 2**20
    assert _config("--no-grpc").grpc_port is None


def test_environment_variables_set_defaults_and_flags_win(monkeypatch):
    monkeypatch.setenv("TASKANCHOR_HTTP_PORT", "9000")
    monkeypatch.setenv("TASKANCHOR_CHECKPOINT", "/from-env")
    monkeypatch.setenv("TASKANCHOR_MAX_BATCH_SIZE", "3")
    monkeypatch.setenv("TASKANCHOR_MAX_SESSIONS_PER_KEY", "2")
    config = _config()
    assert config.sessions.max_sessions_per_key == 2
    assert _config("--max-sessions-per-key", "5").sessions.max_sessions_per_key == 5
    assert (config.http_port, config.model.checkpoint, config.batching.max_batch_size) == (
        9000,
        "/from-env",
        3,
    )
    assert _config("--http-port", "9001").http_port == 9001
    monkeypatch.setenv("TASKANCHOR_GRPC_PORT", "not-a-port")
    with pytest.raises(SystemExit):
        _config()


@pytest.mark.parametrize(
    "argv",
    [
        ["--max-batch-size", "0"],
        ["--http-port", "70000"],
        ["--http-port", "9000", "--grpc-port", "9000"],
        ["--threads", "0"],
        ["--session-ttl-s", "0"],
        ["--max-request-mb", "0"],
        ["--max-sessions-per-key", "0"],
        ["--session-active-s", "0"],
    ],
)
def test_an_invalid_configuration_exits_2_before_serving(argv, capsys):
    assert main(["serve", *argv]) == 2


def test_a_missing_checkpoint_exits_1(tmp_path):
    argv = ["serve", "--host", "127.0.0.1", "--http-port", "0", "--grpc-port", "0"]
    assert main([*argv, "--checkpoint", str(tmp_path / "missing"), "--threads", "1"]) == 1
