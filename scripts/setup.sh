#!/usr/bin/env bash
# Create .venv (if needed) and install cbfgen with its pinned dependencies into it.
# Re-running is cheap: the install is skipped while pyproject.toml is unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.cbfgen-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e '.[test,sumo,gym,highway,video]'
    echo "$want" > "$stamp"
fi

# Debian's packages that some tests need, installed where apt-get is available and this runs as
# root; anywhere else nothing is installed and those tests skip, saying which packages they need.
# CBFGEN_NO_SYSTEM_PACKAGES=1 skips this step.
# - the cross compilers and emulators of the cross-target tests and bench
#   (tests/build/test_cross_targets.py, bench/bench_targets.py);
SYSTEM_PACKAGES="gcc-aarch64-linux-gnu gcc-riscv64-linux-gnu qemu-user gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
# - Chromium for the browser tests of view.html (tests/output/test_viewer_browser.py): Playwright
#   drives it at /usr/bin/chromium, its own browser download fails here;
SYSTEM_PACKAGES="$SYSTEM_PACKAGES chromium"
# - a virtual X server with xwininfo for the window of the Gymnasium env's render_mode="human"
#   (tests/gym/test_render_window.py).
SYSTEM_PACKAGES="$SYSTEM_PACKAGES xvfb x11-utils"
NEEDED_BY="the cross-target, browser and window tests"
if [ "${CBFGEN_NO_SYSTEM_PACKAGES:-0}" = 1 ]; then
    echo "setup: CBFGEN_NO_SYSTEM_PACKAGES=1: system packages not installed ($NEEDED_BY will skip)"
elif ! command -v apt-get >/dev/null 2>&1 || ! command -v dpkg >/dev/null 2>&1; then
    echo "setup: no apt-get here: $NEEDED_BY will skip (they need: $SYSTEM_PACKAGES)"
else
    missing=""
    for package in $SYSTEM_PACKAGES; do
        dpkg -s "$package" >/dev/null 2>&1 || missing="$missing $package"
    done
    if [ -z "$missing" ]; then
        :
    elif [ "$(id -u)" != 0 ]; then
        echo "setup: not root, so not installing:$missing ($NEEDED_BY will skip; as root: apt-get install -y$missing)"
    else
        echo "setup: installing the system packages:$missing"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y -q $missing >/dev/null \
            || { apt-get update -q >/dev/null && apt-get install -y -q $missing >/dev/null; } \
            || echo "setup: apt-get could not install$missing: $NEEDED_BY will skip"
    fi
fi
