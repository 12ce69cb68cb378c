#!/usr/bin/env bash
# System libraries the tests need: Mesa's EGL for MuJoCo's offscreen rendering on the CPU.
set -euo pipefail
if ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "Mesa EGL is missing: run 'sudo apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri'" >&2
    exit 1
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    libegl1 libegl-mesa0 libgl1-mesa-dri
