"""deploy/grafana: every metric and label the dashboard queries exists on a live server's
/metrics, and the scrape config points Prometheus at that endpoint."""

from __future__ import annotations

import json
import re
from pathlib import Path

import httpx
import numpy as np
from prometheus_client.parser import text_string_to_metric_families

from taskanchor_client import connect

GRAFANA = Path(__file__).resolve().parents[3] / "deploy" / "grafana"
METRIC = re.compile(r"\btaskanchor_[a-z_]+\b")
GROUPING = re.compile(r"\bby \(([^)]*)\)")
MATCHER = re.compile(r"(\w+)\s*(?:=~|!~|!=|=)\s*\"")
SCRAPE_LABELS = {"instance", "job"}  # added by Prometheus when it scrapes, not by the server


def _queries() -> list[str]:
    dashboard = json.loads((GRAFANA / "taskanchor.json").read_text())
    exprs = [t["expr"] for p in dashboard["panels"] for t in p.get("targets", [])]
    exprs += [v["definition"] for v in dashboard["templating"]["list"] if v.get("type") == "query"]
    assert len(exprs) >= 15
    return exprs


def _exposed(metrics_text: str) -> dict[str, set[str]]:
    """Sample name -> the label names it carries, from the Prometheus text exposition."""
    labels: dict[str, set[str]] = {}
    for family in text_string_to_metric_families(metrics_text):
        for sample in family.samples:
            labels.setdefault(sample.name, set()).update(sample.labels)
    return labels


def test_every_metric_the_dashboard_queries_is_on_the_servers_metrics(spawn_server):
    with spawn_server(["taskanchor", "serve"]) as server:
        with connect(server.http_url) as client:
            metadata = client.metadata()
            observation = {
                "images": {
                    c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in metadata.cameras
                },
                "state": np.zeros(metadata.state_dim, np.float32),
            }
            with client.create_session("put the block back where it was", seed=0) as session:
                session.act(observation)
        text = httpx.get(f"{server.http_url}/metrics", timeout=10).text
    exposed = _exposed(text)
    for expr in _queries():
        names = METRIC.findall(expr)
        assert names, expr
        for name in names:
            assert name in exposed, f"{name} (in {expr!r}) is not on /metrics"
        used = {label.strip() for group in GROUPING.findall(expr) for label in group.split(",")}
        used |= set(MATCHER.findall(expr))
        carried = set().union(*(exposed[name] for name in names)) | SCRAPE_LABELS
        assert used <= carried, f"{expr!r} uses labels {used - carried} that /metrics lacks"


def test_the_scrape_config_targets_the_metrics_endpoint():
    text = (GRAFANA / "prometheus.yml").read_text()
    assert re.search(r"^\s*metrics_path: /metrics$", text, re.MULTILINE)
    assert re.search(r"^\s*- job_name: taskanchor$", text, re.MULTILINE)
    assert re.search(r"^\s*- 127\.0\.0\.1:8000\b", text, re.MULTILINE)  # the default HTTP port
