"""`pip install ./client` into a fresh, plain venv works and brings no torch."""

import shutil
import subprocess
import venv
from pathlib import Path

CLIENT = Path(__file__).resolve().parents[2] / "client"


def test_client_installs_alone(tmp_path):
    source = tmp_path / "client"
    # A copy, so the build leaves no build/ or egg-info in the checkout.
    shutil.copytree(
        CLIENT, source, ignore=shutil.ignore_patterns("*.egg-info", "build", "__pycache__")
    )
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    install = subprocess.run(
        [python, "-m", "pip", "install", "--disable-pip-version-check", "-q", str(source)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    check = subprocess.run(
        [
            python,
            "-c",
            "import sys, taskanchor_client, taskanchor_client.runtime, taskanchor_client.codec;"
            "print(taskanchor_client.__file__);"
            "assert 'torch' not in sys.modules;"
            "import importlib.util as u;"
            "print(u.find_spec('torch') is None, u.find_spec('grpc') is None)",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=tmp_path,
    )
    assert check.returncode == 0, check.stderr
    location, no_torch_and_no_grpc = check.stdout.splitlines()
    assert location.startswith(str(env_dir)) and no_torch_and_no_grpc == "True True"
