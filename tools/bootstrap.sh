#!/usr/bin/env bash
# Create .venv (if needed) and install the pinned dependencies and this package.
# Idempotent: a stamp records the hash of the lock file and of setup.py/setup.cfg,
# so a second run with nothing changed returns in well under a second.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv
if [ ! -x "$venv/bin/python" ]; then
  py=$(tools/find_python.sh)
  echo "creating $venv with $py"
  "$py" -m venv "$venv"
fi
minor=$("$venv/bin/python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
lock="requirements/lock-py$minor.txt"
[ -f "$lock" ] || { echo "no lock file $lock for Python $minor" >&2; exit 1; }
want=$(cat "$lock" setup.py setup.cfg package.xml | sha256sum | cut -d' ' -f1)
stamp="$venv/.kp_promp-installed"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  "$venv/bin/python" -m pip install -q -r "$lock"
  "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation --config-settings editable_mode=compat -e .
  echo "$want" > "$stamp"
fi
# Offscreen rendering needs an OSMesa library (Debian/Ubuntu: libosmesa6). It is
# optional: without it renders are skipped with a message.
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get install -y -q libosmesa6 >/dev/null 2>&1 \
      || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libosmesa6 >/dev/null 2>&1; } \
      || echo "note: could not install libosmesa6; offscreen rendering is disabled"
  else
    echo "note: libOSMesa not found (apt install libosmesa6); offscreen rendering is disabled"
  fi
fi
