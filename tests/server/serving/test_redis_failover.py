"""Must-show 1 of issue 26: `taskanchor-sim eval` through HAProxy to 3 replicas sharing Redis,
one replica SIGKILLed mid-run. Every episode completes, and every step stored in Redis (read
from its MONITOR stream: actions, coordinate, memory frames) equals the same seeds run against
one server with no fault; the episodes the killed replica was serving carried on elsewhere.

A forward's numbers depend on which other sessions share its batch, which differs from run to
run even on one server; so both runs use `--max-batch-size 1`, and the comparison sees what a
failover alone changes: the memory a replica rebuilds from snapshot + frames, which is exact.

The default run has a short version (4 episodes of the shortest task); the issue's 16 episodes
(2 per task, 4 workers) are `slow`.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
from support.fleet import (
    VENV_BIN,
    RedisRecorder,
    Replica,
    assert_same_episodes,
    running_fleet,
    serve_argv,
)
from support.redis_process import RedisProcess, running_redis

SEED_START = 30_000
EVAL_TIMEOUT_S = 900
UNBATCHED = ("--max-batch-size", "1")


def _eval(url: str, out: Path, tasks: str, episodes: int, workers: int) -> subprocess.Popen:
    argv = [str(VENV_BIN / "taskanchor-sim"), "eval", "--server", url, "--task", tasks]
    argv += ["--episodes", str(episodes), "--seed-start", str(SEED_START)]
    argv += ["--workers", str(workers), "--video-episodes", "0", "--no-reference", "--no-plots"]
    argv += ["--out", str(out)]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finished(run: subprocess.Popen) -> None:
    _, stderr = run.communicate(timeout=EVAL_TIMEOUT_S)
    assert run.returncode == 0, stderr
    assert "Traceback" not in stderr


def _coordinates(out: Path) -> dict[tuple[str, int], tuple[int, list[float]]]:
    """(task, seed) -> (env steps, predicted coordinate at each call) from results.json."""
    results = json.loads((out / "results.json").read_text())
    return {
        (task, episode["seed"]): (episode["steps"], episode["coordinates"])
        for task, row in results["tasks"].items()
        for episode in row["per_episode"]
    }


def _baseline(redis: RedisProcess, tmp_path: Path, tasks: str, episodes: int, workers: int):
    """The same seeds against one replica, nothing killed: its stored steps and results."""
    redis.client().flushall()
    recorder = RedisRecorder(redis.port)
    argv = serve_argv("default", redis.url, *UNBATCHED)
    replica = Replica(name="alone", argv=argv, log=tmp_path / "alone.log")
    replica.start()
    try:
        _finished(_eval(replica.url, tmp_path / "baseline", tasks, episodes, workers))
    finally:
        replica.kill()
        time.sleep(0.2)  # the last commits reach the recorder
        recorder.close()
    return recorder.episodes(), _coordinates(tmp_path / "baseline")


def _victim(routes: dict[str, list[str]], recorder: RedisRecorder, expected) -> str:
    """The replica serving the open episode with the most steps still to come."""

    def left(session_id: str) -> int:
        episode = recorder.sessions.get(session_id)
        return len(expected.get(episode, [])) - len(recorder.steps.get(session_id, []))

    busiest = max(routes, key=left)
    assert left(busiest) >= 2, "no episode has steps left to move"
    return routes[busiest][-1]


def run_failover(tmp_path: Path, tasks: str, episodes: int, workers: int) -> None:
    with running_redis(tmp_path / "redis") as redis:
        expected, expected_results = _baseline(redis, tmp_path, tasks, episodes, workers)
        total_calls = sum(len(steps) for steps in expected.values())
        redis.client().flushall()
        recorder = RedisRecorder(redis.port)
        with running_fleet(redis, "default", tmp_path, *UNBATCHED) as fleet:
            run = _eval(fleet.proxy.url, tmp_path / "faulted", tasks, episodes, workers)
            deadline = time.monotonic() + EVAL_TIMEOUT_S
            while recorder.committed() < total_calls // 3:  # a third of the way in
                assert run.poll() is None and time.monotonic() < deadline
                time.sleep(0.05)
            victim = _victim(fleet.proxy.routes(), recorder, expected)
            fleet.replica(victim).kill()
            killed_at = len(fleet.proxy.output().splitlines())
            _finished(run)
            time.sleep(0.2)
            routes = fleet.proxy.routes()
            log = fleet.proxy.output().splitlines()
        recorder.close()

    assert _coordinates(tmp_path / "faulted").keys() == expected_results.keys()
    for episode, (steps, coordinates) in _coordinates(tmp_path / "faulted").items():
        want_steps, want = expected_results[episode]
        assert steps == want_steps, episode
        assert coordinates == pytest.approx(want, abs=1e-5), episode
    assert_same_episodes(recorder.episodes(), expected)
    # Episodes on the killed replica when it died went on on the others.
    on_victim = {sid for sid, replicas in routes.items() if victim in replicas}
    moved = {sid for sid in on_victim if routes[sid][-1] != victim}
    assert moved, f"no episode was live on {victim} when it was killed"
    after = [line for line in log[killed_at:] if "/act " in line]
    assert after and not any(line.startswith(victim + " ") for line in after)


def test_failover_of_a_replica_loses_no_episode(tmp_path):
    run_failover(tmp_path, "ObserveAndPick", episodes=4, workers=2)


@pytest.mark.slow
def test_failover_of_a_replica_loses_none_of_16_episodes(tmp_path):
    from taskanchor_sim.tasks import TASKS

    run_failover(tmp_path, ",".join(TASKS), episodes=2, workers=4)
