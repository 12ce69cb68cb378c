"""OUT/index.html as text: escaped, self-contained, one row per episode with its files."""

from __future__ import annotations

import re

from taskanchor_sim.evaluation import CallRecord, EpisodeOutcome, build_results
from taskanchor_sim.evaluation.report import EpisodeMedia, render_report
from taskanchor_sim.metrics import EpisodeResult

HOSTILE = '<script>alert("x")</script> & "quotes"'


def _outcome(seed: int, success: bool, failure: str | None) -> EpisodeOutcome:
    result = EpisodeResult("Checkout", seed, success, success, 5 if success else 2, 5, 80, failure)
    return EpisodeOutcome(result, (CallRecord(0, 0.1, 0.0, 3.0),))


def test_run_text_is_escaped_and_nothing_is_fetched_from_elsewhere():
    outcomes = {"Checkout": [_outcome(1, True, None), _outcome(2, False, HOSTILE)]}
    results = build_results(outcomes, run={"command": f"taskanchor-sim eval {HOSTILE}"})
    media = {("Checkout", 1): EpisodeMedia("videos/Checkout_seed1.mp4", "plots/a b.png")}
    page = render_report(results, media, rerun_file="episodes.rrd")
    assert "<script" not in page
    assert page.count("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp;") == 2
    assert page.count('<tr class="episode">') == 2
    assert 'src="videos/Checkout_seed1.mp4"' in page and 'src="plots/a%20b.png"' in page
    assert page.count("<video") == 1 and page.count("<img") == 1  # episode 2 has no files
    links = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert links and all("://" not in link and not link.startswith("/") for link in links)
    assert "failed: &lt;script&gt;" in page and "success" in page
