#!/usr/bin/env bash
# On a machine with a CUDA device: benchmarks/results/gpu.md (the adapter at paper shapes, the
# default policy end to end, the capacity run) in under 8 minutes. Run from a checkout whose venv
# holds a CUDA build of torch (install it first, then `make .venv/.dev-installed`).
#   bash benchmarks/gpu.sh              # writes benchmarks/results/gpu.md, gpu.json, gpu-capacity.*
#   bash benchmarks/gpu.sh --dry-run    # the same run on the CPU at tiny shapes
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
export MUJOCO_GL=${MUJOCO_GL:-egl}
timeout 480 "$BIN/taskanchor-bench" gpu --out "${OUT:-benchmarks/results}" "$@"
