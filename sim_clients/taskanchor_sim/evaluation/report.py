"""OUT/index.html: one page tying an evaluation's results, videos and plots together.

The page is self-contained apart from the files beside it (videos/*.mp4, plots/*.png, an .rrd):
inline CSS, no script, no fonts or styles from elsewhere, so it opens offline and from an
archive. Every piece of text that came from a run (task names, failure reasons, the command)
is HTML-escaped.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from taskanchor_sim.evaluation.results import RATES

REPORT_NAME = "index.html"
_STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; vertical-align: top; }
th:first-child, td:first-child { text-align: left; }
tr.mean td { font-weight: bold; }
tr.reference td { color: #555; font-style: italic; }
td.ok { color: #1a7f37; } td.fail { color: #b42318; }
dl { display: grid; grid-template-columns: max-content auto; gap: 0.1em 1em; }
dt { font-weight: bold; } dd { margin: 0; font-family: monospace; white-space: pre-wrap; }
video, img { display: block; max-width: 480px; }
"""


@dataclass(frozen=True)
class EpisodeMedia:
    """The files written for one episode, relative to OUT (None: not written)."""

    video: str | None = None
    plot: str | None = None


def write_report(
    out: Path,
    results: Mapping[str, Any],
    media: Mapping[tuple[str, int], EpisodeMedia],
    rerun_file: str | None = None,
) -> Path:
    """Write OUT/index.html for `results` (as `build_results` makes them); returns its path."""
    path = out / REPORT_NAME
    path.write_text(render_report(results, media, rerun_file), encoding="utf-8")
    return path


def render_report(
    results: Mapping[str, Any],
    media: Mapping[tuple[str, int], EpisodeMedia],
    rerun_file: str | None = None,
) -> str:
    run = results.get("run", {})
    title = f"TaskAnchor evaluation: {_policy_name(run)}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        _run_block(run, rerun_file),
        "<h2>Results</h2>",
        _results_table(results),
        "<h2>Episodes</h2>",
        _episodes_table(results["tasks"], media),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _policy_name(run: Mapping[str, Any]) -> str:
    policy = run.get("policy") or {}
    name = policy.get("model_name") or run.get("checkpoint") or run.get("server") or "policy"
    variant = policy.get("variant")
    return f"{name} ({variant})" if variant else str(name)


def _run_block(run: Mapping[str, Any], rerun_file: str | None) -> str:
    keys = ("server", "checkpoint", "transport", "protocol", "seed_start", "episodes_per_task")
    rows = [(k, run[k]) for k in keys if k in run]
    policy = run.get("policy") or {}
    if "trained" in policy:
        rows.append(("trained", policy["trained"]))
    if "wall_s" in run:
        rows.append(("wall time", f"{run['wall_s']:.1f} s with {run.get('workers', 1)} worker(s)"))
    rows += [(k, run[k]) for k in ("finished", "machine", "command") if k in run]
    items = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in rows)
    files = '<a href="results.json">results.json</a>'
    if rerun_file is not None:
        files += f', <a href="{_href(rerun_file)}">{_e(rerun_file)}</a> (open with rerun)'
    return f"<dl>{items}<dt>files</dt><dd>{files}</dd></dl>"


def _rate(value: float | None) -> str:
    return "" if value is None else f"{100 * value:.1f} %"


def _results_table(results: Mapping[str, Any]) -> str:
    """Per task the policy's rates, then the mean, then each reference's mean (expert and the
    no-memory expert), so the policy's row reads between its upper reference and chance."""
    head = "".join(
        f"<th>{h}</th>"
        for h in ("task", "episodes", "SR", "TSR", "CSR", "p MAE", "latency ms", "mean steps")
    )
    rows = [_rate_row(task, row, "") for task, row in results["tasks"].items()]
    rows.append(_rate_row("mean", results["mean"], "mean"))
    for name, reference in results.get("reference", {}).items():
        rows.append(_rate_row(f"reference: {name}", reference["mean"], "reference"))
    return f'<table id="results"><tr>{head}</tr>{"".join(rows)}</table>'


def _rate_row(label: str, row: Mapping[str, Any], css: str) -> str:
    mae, latency, steps = (row.get(k) for k in ("coordinate_mae", "mean_latency_ms", "mean_steps"))
    cells = [
        _e(label),
        _e(row["episodes"]),
        *(_rate(row.get(k)) for k in RATES),
        "" if mae is None else f"{mae:.3f}",
        "" if latency is None else f"{latency:.1f}",
        "" if steps is None else f"{steps:.0f}",
    ]
    tds = "".join(f"<td>{c}</td>" for c in cells)
    return f'<tr class="{css}">{tds}</tr>' if css else f"<tr>{tds}</tr>"


def _episodes_table(
    tasks: Mapping[str, Mapping[str, Any]], media: Mapping[tuple[str, int], EpisodeMedia]
) -> str:
    head = "".join(
        f"<th>{h}</th>"
        for h in ("task", "seed", "outcome", "stages", "steps", "p MAE", "video", "p vs p*")
    )
    rows = [
        _episode_row(task, episode, media.get((task, episode["seed"]), EpisodeMedia()))
        for task, row in tasks.items()
        for episode in row["per_episode"]
    ]
    return f'<table id="episodes"><tr>{head}</tr>{"".join(rows)}</table>'


def _episode_row(task: str, episode: Mapping[str, Any], files: EpisodeMedia) -> str:
    outcome = _outcome(episode)
    mae = episode.get("coordinate_mae")
    video = (
        f'<video controls preload="metadata" src="{_href(files.video)}"></video>'
        if files.video
        else ""
    )
    name = f"{task} seed {episode['seed']}"
    plot = f'<img src="{_href(files.plot)}" alt="{_e("p vs p*, " + name)}">' if files.plot else ""
    cells = [
        f"<td>{_e(task)}</td>",
        f"<td>{_e(episode['seed'])}</td>",
        f'<td class="{"ok" if episode["success"] else "fail"}">{_e(outcome)}</td>',
        f"<td>{_e(episode['stages'])} / {_e(episode['num_milestones'])}</td>",
        f"<td>{_e(episode['steps'])}</td>",
        f"<td>{'' if mae is None else f'{mae:.3f}'}</td>",
        f"<td>{video}</td>",
        f"<td>{plot}</td>",
    ]
    return f'<tr class="episode">{"".join(cells)}</tr>'


def _outcome(episode: Mapping[str, Any]) -> str:
    if episode["success"]:
        return "success"
    return f"failed: {episode['failure']}" if episode.get("failure") else "not done (horizon)"


def _href(relative: str) -> str:
    """A link to a file beside the page: each path segment percent-encoded."""
    return _e(quote(relative))
