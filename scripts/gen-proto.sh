#!/usr/bin/env bash
# Generate the Python stubs of proto/ into the client package (the server imports them from there).
# Usage: scripts/gen-proto.sh [PYTHON]   (needs grpcio-tools; `make proto` runs it)
set -euo pipefail
cd "$(dirname "$0")/.."
python="${1:-python3}"
out=client/taskanchor_client/proto
mkdir -p "$out"
"$python" -m grpc_tools.protoc -I proto/taskanchor/v1 \
    --python_out="$out" --pyi_out="$out" --grpc_python_out="$out" policy.proto
# protoc writes a top-level import; the stubs live inside a package.
sed -i 's/^import policy_pb2 as policy__pb2$/from taskanchor_client.proto import policy_pb2 as policy__pb2/' \
    "$out/policy_pb2_grpc.py"
