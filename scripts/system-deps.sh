#!/usr/bin/env bash
# System libraries the tests need: Mesa's EGL for MuJoCo's offscreen rendering on the CPU.
set -euo pipefail
if ! ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "Mesa EGL is missing: run 'sudo apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri'" >&2
        exit 1
    fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri
fi

# Browser tests (the evaluation report, tests/sim_clients/test_report_browser.py): Debian's
# chromium, driven headless by Playwright (no browser download of Playwright's own).
if [ ! -x /usr/bin/chromium ]; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "chromium is missing: run 'sudo apt-get install chromium'" >&2
        exit 1
    fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium
fi
