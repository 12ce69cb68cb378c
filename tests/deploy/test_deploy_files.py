"""deploy/ checked against the server itself (no Docker engine or cluster here): every replica's
command and environment parse with `taskanchor serve`'s real flags into a config on the shared
Redis, ports and probe paths are the server's, HAProxy accepts its config with the compose and
the Kubernetes environment, and the Kubernetes ConfigMap is that very file. The tests of
tests/server/serving/test_redis_*.py run the same topology as plain processes."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml
from support.fleet import HAPROXY_CONFIG, haproxy_binary

from taskanchor.cli import serve
from taskanchor.serving import (
    ApiKeys,
    BatchingConfig,
    InMemorySessionStore,
    PolicyService,
    ServerConfig,
    SessionLimits,
)
from taskanchor.serving.metrics import ServerMetrics
from taskanchor.serving.transports.http import HttpFrontend

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
COMPOSE = yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def _kubernetes(name: str) -> list[dict[str, Any]]:
    return list(yaml.safe_load_all((DEPLOY / "kubernetes" / name).read_text()))


def _kind(documents: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    return next(d for d in documents if d["kind"] == kind)


def _served_config(argv: list[str], env: dict[str, str], monkeypatch) -> ServerConfig:
    """What `taskanchor serve` makes of this command line and environment."""
    assert argv[:2] == ["taskanchor", "serve"]
    flags = {serve._env_name(action) for action in _serve_flags()}
    for name, value in env.items():
        assert name in flags, f"{name} is no variable of taskanchor serve"
        monkeypatch.setenv(name, value)
    parser = argparse.ArgumentParser()
    serve.add_parser(parser.add_subparsers())
    return serve.config_from_args(parser.parse_args(argv[1:]))


def _serve_flags() -> list[str]:
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    serve.add_parser(subparsers)
    actions = subparsers.choices["serve"]._actions
    return [flag for action in actions for flag in action.option_strings if flag.startswith("--")]


def _http_paths() -> set[str]:
    store = InMemorySessionStore(SessionLimits())
    service = PolicyService(lambda: None, store, BatchingConfig(), ServerMetrics())  # never loads
    app = HttpFrontend(service, ApiKeys(), 2**20).build_app()
    return {route.path for route in app.routes}


def _haproxy_check(env: dict[str, str], monkeypatch) -> None:
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    checked = subprocess.run(
        [haproxy_binary(), "-c", "-f", str(HAPROXY_CONFIG)], capture_output=True, text=True
    )
    assert checked.returncode == 0, checked.stdout + checked.stderr


def test_compose_replicas_serve_on_the_shared_redis(monkeypatch):
    services = COMPOSE["services"]
    replicas = {name: s for name, s in services.items() if name.startswith("replica-")}
    assert len(replicas) == 3
    for replica in replicas.values():
        config = _served_config(replica["command"], replica["environment"], monkeypatch)
        store = urlsplit(config.session_store)
        assert (store.hostname, store.port) == ("redis", 6379)
        assert replica["depends_on"]["redis"]["condition"] == "service_healthy"
        probe = " ".join(replica["healthcheck"]["test"])
        assert f"http://127.0.0.1:{config.http_port}/readyz" in probe
    assert "--appendonly yes" in " ".join(services["redis"]["command"])
    proxy = services["proxy"]["environment"]
    assert proxy == {
        "TASKANCHOR_PROXY_BIND": ":8080",
        **{f"TASKANCHOR_REPLICA_{n}": f"replica-{n}:8000" for n in (1, 2, 3)},
    }
    assert services["proxy"]["ports"] == ["8080:8080"]
    assert (
        "./haproxy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro"
        in (services["proxy"]["volumes"])
    )
    _haproxy_check(proxy, monkeypatch)


def test_kubernetes_deployment_probes_and_services(monkeypatch):
    replicas, redis = _kubernetes("replicas.yaml"), _kubernetes("redis.yaml")
    container = _kind(replicas, "Deployment")["spec"]["template"]["spec"]["containers"][0]
    env = {item["name"]: item["value"] for item in container["env"]}
    config = _served_config(container["args"], env, monkeypatch)
    ports = {port["name"]: port["containerPort"] for port in container["ports"]}
    assert ports == {"http": config.http_port, "grpc": config.grpc_port}
    paths = _http_paths()
    for probe, path in (("readinessProbe", "/readyz"), ("livenessProbe", "/healthz")):
        assert container[probe]["httpGet"] == {"path": path, "port": "http"} and path in paths
    redis_service = _kind(redis, "Service")
    store = urlsplit(config.session_store)
    assert store.hostname == redis_service["metadata"]["name"]
    assert store.port == redis_service["spec"]["ports"][0]["port"]
    headless = _kind(replicas, "Service")
    assert headless["spec"]["clusterIP"] == "None" and headless["spec"]["publishNotReadyAddresses"]

    proxy = _kubernetes("proxy.yaml")
    assert _kind(proxy, "ConfigMap")["data"]["haproxy.cfg"] == HAPROXY_CONFIG.read_text()
    haproxy = _kind(proxy, "Deployment")["spec"]["template"]["spec"]["containers"][0]
    proxy_env = {item["name"]: item["value"] for item in haproxy["env"]}
    host, port = proxy_env["TASKANCHOR_REPLICAS_DNS"].rsplit(":", 1)
    assert host.split(".")[0] == headless["metadata"]["name"]
    assert int(port) == headless["spec"]["ports"][0]["port"] == config.http_port
    _haproxy_check(proxy_env, monkeypatch)


def test_haproxy_checks_and_routes_by_the_servers_own_paths():
    text = HAPROXY_CONFIG.read_text()
    paths = _http_paths()
    assert "option httpchk GET /readyz" in text and "/readyz" in paths
    assert "/v1/sessions/{session_id}/act" in paths  # field 4 of the path is the session id
    assert "path,field(4,/) if { path_beg /v1/sessions/ }" in text
    assert "hash-type consistent" in text and "balance hash var(txn.session)" in text


def test_the_image_installs_the_redis_client():
    dockerfile = (DEPLOY.parent / "Dockerfile").read_text()
    assert '"./server[redis]"' in dockerfile


@pytest.mark.parametrize("store", ["redis://", "postgres://db:5432/0", "redis://h:1/x"])
def test_a_bad_session_store_is_refused(store):
    with pytest.raises(ValueError, match=r"session_store|database"):
        ServerConfig(session_store=store)
