"""The Dockerfile: hadolint passes, and its exact command line (ENTRYPOINT + CMD, with its ENV,
ports replaced by free ones) serves; its HEALTHCHECK command passes against it."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[3]
DOCKERFILE = ROOT / "Dockerfile"
VENV_BIN = Path(sys.executable).parent


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of every instruction, continuation lines joined."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    found = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            keyword, _, rest = line.partition(" ")
            found.append((keyword.upper(), rest.strip()))
    return found


def one(keyword: str) -> str:
    matches = [rest for kw, rest in instructions() if kw == keyword]
    assert len(matches) == 1, f"expected one {keyword}, got {matches}"
    return matches[0]


def exec_form(arguments: str) -> list[str]:
    value = json.loads(arguments)
    assert isinstance(value, list) and all(isinstance(v, str) for v in value), arguments
    return value


def command_line() -> list[str]:
    entrypoint = [rest for kw, rest in instructions() if kw == "ENTRYPOINT"]
    return (exec_form(entrypoint[0]) if entrypoint else []) + exec_form(one("CMD"))


def environment() -> dict[str, str]:
    """The TASKANCHOR_* variables the image sets (PATH and the like are the image's own)."""
    env = {}
    for kw, rest in instructions():
        if kw == "ENV":
            for key, value in re.findall(r"(\w+)=(\S+)", rest):
                if key.startswith("TASKANCHOR_"):
                    env[key] = value
    return env


def healthcheck() -> list[str]:
    arguments = one("HEALTHCHECK")
    return exec_form(arguments[arguments.index("CMD") + len("CMD") :].strip())


def test_hadolint_passes():
    result = subprocess.run(
        [str(VENV_BIN / "hadolint"), str(DOCKERFILE)], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_image_is_cpu_by_default_non_root_and_exposes_both_ports():
    args = dict(rest.split("=", 1) for kw, rest in instructions() if kw == "ARG" and "=" in rest)
    assert args["BASE_IMAGE"] == "python:3.11-slim"
    assert args["TORCH_INDEX_URL"] == "https://download.pytorch.org/whl/cpu"
    assert one("FROM") == "${BASE_IMAGE}"
    assert one("EXPOSE").split() == ["8000", "50051"]
    user = one("USER").split(":")[0]
    assert user.isdigit() and int(user) != 0
    copied = [rest.split()[0] for kw, rest in instructions() if kw == "COPY"]
    assert copied == ["constraints.txt", "client", "server"]
    assert re.search(r"^torch==\S+", (ROOT / "constraints.txt").read_text(), re.MULTILINE)
    assert environment() == {
        "TASKANCHOR_HOST": "0.0.0.0",
        "TASKANCHOR_HTTP_PORT": "8000",
        "TASKANCHOR_GRPC_PORT": "50051",
    }


def test_the_dockerfile_command_serves_and_passes_its_healthcheck(spawn_server):
    argv = command_line()
    assert argv == ["taskanchor", "serve"]
    with spawn_server(argv, env=environment()) as server:
        assert httpx.get(f"{server.http_url}/healthz").json() == {"status": "ok"}
        probe_env = {
            **os.environ,
            "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}",
            "TASKANCHOR_HTTP_PORT": server.http_url.rsplit(":", 1)[1],
        }
        probe = subprocess.run(healthcheck(), env=probe_env, capture_output=True, timeout=30)
        assert probe.returncode == 0, probe.stderr
        assert server.stop() == 0  # SIGTERM, as `docker stop` sends: a clean exit
    down = subprocess.run(healthcheck(), env=probe_env, capture_output=True, timeout=30)
    assert down.returncode != 0  # the probe does fail when nothing answers


def test_dockerignore_keeps_the_context_to_the_packages():
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    entries = [line for line in lines if line.strip() and not line.startswith("#")]
    assert entries[0] == "*"  # everything out, then only what the image installs back in
    assert {e for e in entries if e.startswith("!")} == {"!client/", "!server/", "!constraints.txt"}
