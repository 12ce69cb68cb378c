"""Episode results, their aggregate, and the small bookkeeping pieces they rest on."""

from __future__ import annotations

import numpy as np
import pytest

from taskanchor_sim.events import Dwell, RisingEdge, Streak
from taskanchor_sim.metrics import Aggregate, EpisodeResult
from taskanchor_sim.stages import StageTracker


def _result(seed, success, goal, stages, failure=None):
    return EpisodeResult("T", seed, success, goal, stages, 4, 100, failure)


def test_aggregate_success_tsr_and_csr():
    results = [
        _result(0, True, True, 4),
        _result(1, False, False, 2, "pressed the button more than once"),
        _result(2, False, True, 3),
        _result(3, False, False, 0),
    ]
    summary = Aggregate.from_results("T", results)
    assert summary.episodes == 4
    assert summary.success_rate == 0.25
    assert summary.tsr == 0.5
    assert summary.csr == pytest.approx((1 + 0.5 + 0.75 + 0) / 4)
    assert summary.failures == {"pressed the button more than once": 1, "timed out": 2}
    assert set(summary.to_dict()) >= {"task", "episodes", "success_rate", "tsr", "csr"}


def test_result_from_info():
    info = {
        "success": False,
        "goal_reached": False,
        "stages": (True, True, False),
        "num_milestones": 3,
        "failure": "moved while the cue was shown",
    }
    result = EpisodeResult.from_info("ObserveAndPick", 7, 12, info)
    assert result.stages_completed == 2 and result.completion == pytest.approx(2 / 3)


def test_invalid_results_are_rejected():
    with pytest.raises(ValueError, match="stages_completed"):
        _result(0, True, True, 5)
    with pytest.raises(ValueError, match="no episodes"):
        Aggregate.from_results("T", [])


def test_stage_tracker_checks_stages_in_order():
    tracker = StageTracker(("a", "b", "c"))
    done = {1}  # stage b is satisfied but a is not: nothing passes
    tracker.advance(lambda i: i in done)
    assert tracker.completed == 0 and tracker.milestone == 0
    done = {0, 1}
    tracker.advance(lambda i: i in done)
    assert tracker.stages == (True, True, False) and tracker.milestone == 2
    tracker.advance(lambda i: True)
    assert tracker.success and tracker.milestone == 2  # capped at M - 1


def test_rising_edge_counts_with_hysteresis():
    edge = RisingEdge(on=0.6, off=0.3)
    events = [edge.update(v) for v in (0.0, 0.7, 0.5, 0.8, 0.2, 0.9)]
    assert events == [False, True, False, False, False, True]
    assert edge.count == 2
    with pytest.raises(ValueError):
        RisingEdge(on=0.1, off=0.2)


def test_streak():
    streak = Streak()
    assert [streak.update(h) for h in (True, True, False, True)] == [1, 2, 0, 1]


def test_dwell_counts_steps_in_place_and_restarts_where_the_point_strays():
    dwell = Dwell(radius=0.01, last=np.zeros(3))
    points = ([0, 0, 0], [0.006, 0, 0], [-0.004, 0.005, 0], [0.02, 0, 0], [0.027, 0, 0])
    assert [dwell.update(np.array(p)) for p in points] == [1, 2, 3, 0, 1]
    assert dwell.update(np.zeros(3), eligible=False) == 0
    assert dwell.update(np.zeros(3)) == 1  # the step began where the last point was


def test_dwell_counts_exact_stillness_as_a_streak_of_still_steps():
    dwell, streak = Dwell(radius=0.01, last=np.zeros(3)), Streak()
    points = [np.zeros(3)] * 3 + [np.full(3, 0.05)] + [np.full(3, 0.05)] * 4
    assert [dwell.update(p) for p in points] == [streak.update(True) for _ in range(3)] + [
        streak.update(False)
    ] + [streak.update(True) for _ in range(4)]
