#!/usr/bin/env bash
# System packages the tests need: Mesa's EGL for MuJoCo's offscreen rendering on the CPU,
# redis-server and HAProxy for the replicated deployment's tests (docs/scaling.md), and chromium
# for the browser tests.
set -euo pipefail
missing=()
ldconfig -p | grep -q 'libEGL_mesa.so.0' || missing+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
command -v redis-server >/dev/null || missing+=(redis-server)
command -v haproxy >/dev/null || missing+=(haproxy)
# the browser tests (the evaluation report, the dashboard) drive Debian's chromium headless
[ -x /usr/bin/chromium ] || missing+=(chromium)
if [ "${#missing[@]}" -eq 0 ]; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "missing system packages: run 'sudo apt-get install ${missing[*]}'" >&2
    exit 1
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
