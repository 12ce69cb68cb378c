"""The evaluation report (OUT/index.html) in real headless Chromium: every episode has its row,
every video its metadata, every plot its pixels; a screenshot is kept under the test's tmp dir."""

from __future__ import annotations

from contextlib import contextmanager

from support.browser import chromium_page
from support.scripted_policy import PROTOCOL, HoldStill

from taskanchor_sim.evaluation import collect, expert_reference, plan_jobs, run_jobs, write_outputs
from taskanchor_sim.references import present_only_reference

TASK, EPISODES, SEED = "ObserveAndPick", 2, 10_000
LOADED = """() => {
    const videos = [...document.querySelectorAll("video")];
    const images = [...document.querySelectorAll("img")];
    return videos.every(v => v.readyState >= 1) && images.every(i => i.complete);
}"""


def _two_episode_run(out):
    @contextmanager
    def opener(instruction, seed):
        yield HoldStill()

    jobs = plan_jobs([TASK], episodes=EPISODES, seed_start=SEED, video_episodes=1)
    outcomes, _ = collect(run_jobs(jobs, opener, PROTOCOL), len(jobs), progress=False)
    reference = {
        "expert": expert_reference([TASK], EPISODES, SEED),
        "no-memory": present_only_reference([TASK], EPISODES, SEED),
    }
    write_outputs(out, outcomes, reference, {"command": "taskanchor-sim eval <test>"})


def test_the_report_shows_every_episode_with_its_video_and_plot(tmp_path):
    out = tmp_path / "eval"
    _two_episode_run(out)
    errors: list[str] = []
    with chromium_page(errors) as page:
        page.goto((out / "index.html").as_uri())
        page.wait_for_function(LOADED, timeout=20_000)
        rows = page.locator("#episodes tr.episode")
        assert rows.count() == EPISODES
        assert [rows.nth(i).locator("td").nth(1).inner_text() for i in range(EPISODES)] == [
            str(SEED + i) for i in range(EPISODES)
        ]
        references = page.locator("#results tr.reference td:first-child").all_inner_texts()
        assert references == ["reference: expert", "reference: no-memory"]
        durations = page.eval_on_selector_all("video", "vs => vs.map(v => v.duration)")
        assert len(durations) == 1 and all(d > 0 for d in durations)  # one video was recorded
        widths = page.eval_on_selector_all("img", "is => is.map(i => i.naturalWidth)")
        assert len(widths) == EPISODES and all(w > 0 for w in widths)
        page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
    assert errors == []
    assert (tmp_path / "report.png").stat().st_size > 10_000
