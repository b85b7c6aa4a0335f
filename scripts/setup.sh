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
# Debian's Chromium for the browser tests of view.html (tests/output/test_viewer_browser.py; they
# skip without it). Playwright drives it at /usr/bin/chromium: its own browser download fails here.
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
        || echo "setup.sh: could not install chromium; the browser tests will be skipped" >&2
fi
