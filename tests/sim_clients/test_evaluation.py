import json
from contextlib import contextmanager

import av
import numpy as np
from support.scripted_policy import PROTOCOL, HoldStill

from taskanchor_sim.evaluation import collect, plan_jobs, run_episode, run_jobs, write_outputs
from taskanchor_sim.tasks import TASKS


def test_an_episode_calls_the_policy_at_every_replanning_point():
    policy = HoldStill()
    outcome = run_episode("ObserveAndPick", 10_000, policy, PROTOCOL)
    horizon = TASKS["ObserveAndPick"].horizon
    assert outcome.result.steps == horizon and not outcome.result.success  # it never picks
    assert policy.calls == len(outcome.calls) == -(-horizon // 10)
    assert [c.tick for c in outcome.calls] == list(range(0, horizon, 10))
    assert all(0.0 <= c.target < 1.0 for c in outcome.calls)
    assert outcome.coordinate_mae == np.mean([abs(0.25 - c.target) for c in outcome.calls])


def test_outputs_hold_results_videos_and_plots(tmp_path):
    @contextmanager
    def opener(instruction, seed):
        assert instruction == TASKS["ObserveAndPick"].instruction
        yield HoldStill()

    jobs = plan_jobs(["ObserveAndPick"], episodes=2, seed_start=10_000, video_episodes=1)
    outcomes, _ = collect(run_jobs(jobs, opener, PROTOCOL), len(jobs), progress=False)
    write_outputs(tmp_path, outcomes, {}, {"note": "test"})
    results = json.loads((tmp_path / "results.json").read_text())
    row = results["tasks"]["ObserveAndPick"]
    assert row["episodes"] == 2 and row["success_rate"] == 0.0
    assert [e["seed"] for e in row["per_episode"]] == [10_000, 10_001]
    assert results["mean"]["episodes"] == 2
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1
    with av.open(str(videos[0])) as container:
        assert sum(1 for _ in container.decode(video=0)) == TASKS["ObserveAndPick"].horizon + 1
    plots = sorted((tmp_path / "plots").glob("*.png"))
    assert len(plots) == 2 and all(p.stat().st_size > 1000 for p in plots)
