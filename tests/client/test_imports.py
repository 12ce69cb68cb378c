"""The client package stands alone: no torch, no server package, grpc only when asked for."""

import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "client" / "taskanchor_client"
SUBMODULES = sorted(
    "taskanchor_client"
    + "".join(f".{part}" for part in path.relative_to(PACKAGE).with_suffix("").parts)
    for path in PACKAGE.rglob("*.py")
    if path.name != "__init__.py"
)
MODULES = ["taskanchor_client", "taskanchor_client.proto", *SUBMODULES]

GRPC_MODULES = ("taskanchor_client.grpc", "taskanchor_client.proto.policy_pb2_grpc")
CHECK = """
import importlib, sys
importlib.import_module({module!r})
assert "torch" not in sys.modules, "torch was imported"
server = [m for m in sys.modules if m == "taskanchor" or m.startswith("taskanchor.")]
assert not server, f"server modules imported: {{server}}"
print(sorted(m for m in sys.modules if m.split(".")[0] == "grpc"))
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )


def test_every_module_is_listed():
    assert {
        "taskanchor_client.codec",
        "taskanchor_client.grpc",
        "taskanchor_client.runtime",
    } <= set(MODULES)


@pytest.mark.parametrize("module", MODULES)
def test_module_imports_without_torch_or_server(module):
    result = _run(CHECK.format(module=module))
    assert result.returncode == 0, result.stderr
    grpc_loaded = result.stdout.strip() != "[]"
    # Only the gRPC transport and the generated gRPC stubs may pull in grpc.
    assert grpc_loaded == (module in GRPC_MODULES)


BLOCK_GRPC = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("grpc", "grpc_health") or name.startswith("google.protobuf"):
            raise ImportError(f"No module named {name!r} (blocked by the test)")
sys.meta_path.insert(0, Block())
"""


def test_package_works_without_grpcio():
    code = (
        BLOCK_GRPC
        + """
import numpy as np
import taskanchor_client
from taskanchor_client import codec, HttpPolicyClient, RobotLoop, RMBENCH, connect
assert codec.unpackb(codec.packb(np.arange(3))).tolist() == [0, 1, 2]
connect("http://localhost:8000").close()
try:
    taskanchor_client.GrpcPolicyClient
except ImportError as error:
    print(error)
else:
    raise SystemExit("GrpcPolicyClient imported without grpcio")
"""
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr
    assert "pip install 'taskanchor-client[grpc]'" in result.stdout
