"""End to end: `taskanchor-sim eval` against a live default-policy server, over HTTP and over
gRPC, writes results.json of the documented shape, the videos, the coordinate plots and the
report tying them together."""

from __future__ import annotations

import json

import av
import pytest
from PIL import Image
from support.tiny_policy import save_tiny_checkpoint

TASKS = ("ObserveAndPick", "CuedMatching")  # the shortest horizons: 150 and 300 steps
EPISODES = 2
SEED_START = 20_000
TASK_ROW = {"episodes", "success_rate", "tsr", "csr", "per_episode"}
EPISODE_ROW = {"seed", "success", "stages", "steps", "policy_calls", "mean_latency_ms"}


@pytest.mark.parametrize(("transport", "workers"), [("http", 1), ("grpc", 2)])
def test_eval_writes_results_videos_and_plots(policy_server, run_sim, tmp_path, transport, workers):
    out = tmp_path / "eval"
    argv = ["eval", "--server", policy_server.url(transport), "--task", ",".join(TASKS)]
    argv += ["--episodes", str(EPISODES), "--seed-start", str(SEED_START)]
    argv += ["--workers", str(workers), "--video-episodes", "1", "--out", str(out)]
    finished = run_sim(argv)
    assert finished.returncode == 0, finished.stderr
    assert "Traceback" not in finished.stderr
    execution = policy_server.metadata()["execution_horizon"]

    results = json.loads((out / "results.json").read_text())
    assert {"tasks", "mean", "reference", "run"} <= set(results)
    assert list(results["tasks"]) == list(TASKS)  # the order asked for, not the finish order
    seeds = [SEED_START + i for i in range(EPISODES)]
    for row in results["tasks"].values():
        assert set(row) >= TASK_ROW and row["episodes"] == EPISODES
        assert all(0.0 <= row[rate] <= 1.0 for rate in ("success_rate", "tsr", "csr"))
        assert [episode["seed"] for episode in row["per_episode"]] == seeds
        for episode in row["per_episode"]:
            assert set(episode) >= EPISODE_ROW
            # One policy call at every replanning point, each one timed.
            assert episode["policy_calls"] == -(-episode["steps"] // execution) >= 1
            assert episode["mean_latency_ms"] > 0
    assert results["mean"]["episodes"] == len(TASKS) * EPISODES
    for name in ("expert", "no-memory"):  # the two local reference rows, on the same seeds
        assert set(results["reference"][name]["tasks"]) == set(TASKS)
        assert results["reference"][name]["mean"]["episodes"] == len(TASKS) * EPISODES
    run = results["run"]
    assert run["transport"] == transport and run["workers"] == workers
    assert run["seed_start"] == SEED_START and run["episodes_per_task"] == EPISODES
    assert run["wall_s"] > 0
    assert f"in {run['wall_s']:.1f} s (wall time)" in finished.stdout

    steps = {
        f"{task}_seed{episode['seed']}": episode["steps"]
        for task, row in results["tasks"].items()
        for episode in row["per_episode"]
    }
    videos = sorted((out / "videos").iterdir())
    assert [v.name for v in videos] == sorted(f"{task}_seed{SEED_START}.mp4" for task in TASKS)
    for video in videos:
        with av.open(str(video)) as container:
            frames = sum(1 for _ in container.decode(video=0))
        assert frames == steps[video.stem] + 1  # the reset frame, then one per step

    plots = sorted((out / "plots").iterdir())
    assert [p.stem for p in plots] == sorted(steps)
    for plot in plots:
        with Image.open(plot) as image:
            assert image.format == "PNG" and image.width > 100 and image.height > 100
            assert image.convert("L").getextrema()[0] < 128  # something is drawn on it

    report = (out / "index.html").read_text()  # every episode, both reference rows, the files
    assert report.count('<tr class="episode">') == len(TASKS) * EPISODES
    assert "reference: expert" in report and "reference: no-memory" in report
    assert all(f'src="videos/{v.name}"' in report for v in videos)
    assert all(f'src="plots/{p.name}"' in report for p in plots)


def test_a_server_of_motion_states_is_given_motion_states(start_policy_server, run_sim, tmp_path):
    """The server's metadata names a state of 10 values: the workers' envs give the gripper's
    pose and its last step's change (a state of 5 would be refused by the server, a 4xx)."""
    checkpoint = save_tiny_checkpoint(tmp_path / "tiny", 10, image_size=96, horizon=20)
    with start_policy_server(str(checkpoint)) as served:
        argv = ["eval", "--server", served.http_url, "--task", "ObserveAndPick"]
        argv += ["--episodes", "2", "--workers", "2", "--video-episodes", "0"]
        finished = run_sim([*argv, "--no-reference", "--no-plots", "--out", str(tmp_path / "e")])
    assert finished.returncode == 0, finished.stderr
    results = json.loads((tmp_path / "e" / "results.json").read_text())
    assert results["tasks"]["ObserveAndPick"]["episodes"] == 2


def test_without_a_task_the_server_runs_the_tasks_its_policy_lists(
    start_policy_server, run_sim, tmp_path
):
    from taskanchor_sim.tasks import TASKS as SUITE

    instructions = (SUITE["ObserveAndPick"].instruction,)
    checkpoint = save_tiny_checkpoint(
        tmp_path / "tiny", image_size=96, horizon=20, instructions=instructions
    )
    with start_policy_server(str(checkpoint)) as served:
        argv = ["eval", "--server", served.http_url, "--episodes", "1", "--video-episodes", "0"]
        finished = run_sim([*argv, "--no-reference", "--no-plots", "--out", str(tmp_path / "e")])
    assert finished.returncode == 0, finished.stderr
    results = json.loads((tmp_path / "e" / "results.json").read_text())
    assert list(results["tasks"]) == ["ObserveAndPick"]
