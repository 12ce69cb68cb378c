"""`taskanchor-sim eval` when things go wrong: bad arguments, no server, a server that dies in
the middle of a run, Ctrl-C. Each ends with one line on stderr and an exit status, never a
traceback, and leaves no worker process (nor, for Ctrl-C, any open session) behind."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from taskanchor_sim.cli import main
from taskanchor_sim.evaluation.remote import server_opener

LONG_TASK = "PutBackBlock"  # 300 steps: an episode still runs when the test strikes


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


@contextlib.contextmanager
def socket_without_server() -> Iterator[int]:
    """A port that refuses connections: bound (so no one else takes it), never listening."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        yield sock.getsockname()[1]


def start_eval(
    sim_argv: Callable[[Sequence[str]], list[str]], server_url: str, out: Path, workers: int
) -> subprocess.Popen:
    """The command in a process group of its own, as a shell runs a foreground job."""
    argv = ["eval", "--server", server_url, "--task", LONG_TASK, "--episodes", "6"]
    argv += ["--workers", str(workers), "--no-reference", "--out", str(out)]
    return subprocess.Popen(
        sim_argv(argv),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def test_unknown_task_is_refused_with_the_known_ones(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--server", "http://127.0.0.1:1", "--task", "SwapT,PutBack", "--out", "x"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "unknown task 'PutBack'" in error and "PutBackBlock" in error


def test_an_address_without_a_scheme_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--server", "127.0.0.1:8000", "--out", "x"])
    assert exit_info.value.code == 2
    assert "write http://HOST:PORT or grpc://HOST:PORT" in capsys.readouterr().err


def test_a_grpc_address_with_the_http_transport_is_refused(capsys):
    status = main(["eval", "--server", "grpc://127.0.0.1:1", "--transport", "http", "--out", "x"])
    assert status == 2
    assert "is a gRPC address but transport='http'" in capsys.readouterr().err


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_an_unreachable_server_is_one_line_and_status_1(capsys, tmp_path, scheme):
    with socket_without_server() as port:
        server = ["--server", f"{scheme}://127.0.0.1:{port}", "--ready-timeout", "0.5"]
        status = main(["eval", *server, "--task", LONG_TASK, "--out", str(tmp_path / "out")])
    assert status == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("taskanchor-sim eval: error: server not reachable within 0.5 s")
    assert "Traceback" not in "\n".join(lines) and len(lines) == 2  # "waiting ..." + the error
    assert not (tmp_path / "out").exists()


def spawned_workers(pgid: int) -> int:
    """How many multiprocessing workers run in the process group (read from /proc)."""
    count = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rpartition(")")[2].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
            count += int(fields[2]) == pgid and b"spawn_main" in cmdline
    return count


@pytest.mark.parametrize(
    ("moment", "workers", "transport"),
    [("in episodes", 2, "http"), ("while workers start", 2, "http"), ("in episodes", 1, "grpc")],
)
def test_ctrl_c_stops_the_workers_and_closes_their_sessions(
    policy_server, sim_argv, tmp_path, moment, workers, transport
):
    before = policy_server.active_sessions()
    command = start_eval(sim_argv, policy_server.url(transport), tmp_path / "out", workers)
    try:
        if moment == "in episodes":
            wait_for(lambda: policy_server.active_sessions() == before + workers, 60, "sessions")
        else:  # the workers are still importing: the Ctrl-C must not print their tracebacks
            wait_for(lambda: spawned_workers(command.pid) == workers, 60, "worker processes")
        os.killpg(command.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        _, stderr = command.communicate(timeout=30)
    finally:
        if command.poll() is None:
            os.killpg(command.pid, signal.SIGKILL)
    assert command.returncode == 130, stderr
    assert stderr.rstrip().endswith("taskanchor-sim eval: interrupted; nothing written")
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    wait_for(lambda: group_gone(command.pid), 10, "the worker processes to exit")
    wait_for(lambda: policy_server.active_sessions() == before, 10, "the sessions to close")
    assert not (tmp_path / "out").exists()


def test_a_server_that_dies_mid_run_fails_naming_the_episode(
    start_policy_server, sim_argv, tmp_path
):
    with start_policy_server() as server:
        command = start_eval(sim_argv, server.grpc_url, tmp_path / "out", workers=2)
        try:
            wait_for(lambda: server.active_sessions() == 2, 60, "both workers' sessions")
            server.process.kill()
            _, stderr = command.communicate(timeout=60)
        finally:
            if command.poll() is None:
                os.killpg(command.pid, signal.SIGKILL)
    assert command.returncode == 1, stderr
    last = stderr.rstrip().splitlines()[-1]
    assert last.startswith(f"taskanchor-sim eval: error: {LONG_TASK} seed 1000")
    assert "Traceback" not in stderr
    wait_for(lambda: group_gone(command.pid), 10, "the worker processes to exit")


class InterruptedServer:
    """A client whose server opens or closes the session while Ctrl-C strikes the caller."""

    def __init__(self, strike_on: str) -> None:
        self.strike_on, self.opened, self.closed = strike_on, 0, 0

    def _strike(self, call: str) -> None:
        if call == self.strike_on:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the request is on its way when the interrupt lands

    def create_session(self, instruction: str, seed: int) -> InterruptedServer:
        self._strike("create")
        self.opened += 1  # the server's reply
        return self

    def close(self) -> None:
        self._strike("close")
        self.closed += 1


@pytest.mark.parametrize("strike_on", ["create", "close"])
def test_ctrl_c_while_a_session_opens_or_closes_still_closes_it(strike_on):
    server = InterruptedServer(strike_on)
    with pytest.raises(KeyboardInterrupt), server_opener(server)("pick", seed=0):
        pass
    assert (server.opened, server.closed) == (1, 1)
