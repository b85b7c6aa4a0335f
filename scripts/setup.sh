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

# The cross compilers and emulators of the cross-target tests and bench, and a browser
# (tests/build/test_cross_targets.py, bench/bench_targets.py): Debian's packages, installed
# where apt-get is available and this runs as root. Anywhere else nothing is installed and
# those tests skip, saying which packages they need. CBFGEN_NO_CROSS=1 skips this step.
CROSS_PACKAGES="gcc-aarch64-linux-gnu gcc-riscv64-linux-gnu qemu-user gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
# and Debian's Chromium for the browser tests of view.html (tests/output/test_viewer_browser.py; they
# skip without it): Playwright drives it at /usr/bin/chromium, its own browser download fails here
CROSS_PACKAGES="$CROSS_PACKAGES chromium"
# and a virtual X server with xwininfo for the window of the Gymnasium env's render_mode="human"
# (tests/gym/test_render_window.py; it skips without them)
CROSS_PACKAGES="$CROSS_PACKAGES xvfb x11-utils"
if [ "${CBFGEN_NO_CROSS:-0}" = 1 ]; then
    echo "setup: CBFGEN_NO_CROSS=1: cross-target packages not installed"
elif ! command -v apt-get >/dev/null 2>&1 || ! command -v dpkg >/dev/null 2>&1; then
    echo "setup: no apt-get here: the cross-target tests will skip (they need: $CROSS_PACKAGES)"
else
    missing=""
    for package in $CROSS_PACKAGES; do
        dpkg -s "$package" >/dev/null 2>&1 || missing="$missing $package"
    done
    if [ -z "$missing" ]; then
        :
    elif [ "$(id -u)" != 0 ]; then
        echo "setup: not root, so not installing:$missing (the cross-target tests will skip; as root: apt-get install -y$missing)"
    else
        echo "setup: installing the cross-target packages:$missing"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y -q $missing >/dev/null \
            || { apt-get update -q >/dev/null && apt-get install -y -q $missing >/dev/null; } \
            || echo "setup: apt-get could not install$missing: the cross-target tests will skip"
    fi
fi
