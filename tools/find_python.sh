#!/usr/bin/env bash
# Print a command that runs a CPython 3.12 (preferred) or 3.11 interpreter.
# Handles a plain python3.12 on PATH (Ubuntu 24.04, Jazzy's platform) and a pyenv
# installation where 3.12 exists but is not the active version.
set -u
works() { "$@" -c 'import sys, venv; assert sys.version_info[:2] in ((3, 12), (3, 11))' >/dev/null 2>&1; }
for minor in 12 11; do
  if works "python3.$minor"; then echo "python3.$minor"; exit 0; fi
  if command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E "^3\.$minor\.[0-9]+$" | sort -t. -k3 -n -r); do
      exe="$(pyenv root)/versions/$v/bin/python3.$minor"
      if works "$exe"; then echo "$exe"; exit 0; fi
    done
  fi
done
echo "no Python 3.12 or 3.11 interpreter found (install python3.12 and python3.12-venv)" >&2
exit 1
