#!/usr/bin/env bash
# The device check on a CUDA machine: the CUDA tests, the geometry speed table, hypliloc bench and two training
# epochs, within --budget-s (default 540 s), into one JSON (--out, default runs/device_check.json). The work is
# benchmarks/device_check.py's (its docstring and docs/device-check.md say what runs); this picks the python:
# $DEVICE_CHECK_PY if set, else the repository's .venv (`make install`), else python3. Relative paths in the
# arguments are taken from the current directory.
#
#   bash benchmarks/device_check.sh --out docs/runs/device-check/<gpu>.json
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
if [[ -n "${DEVICE_CHECK_PY:-}" ]]; then
  py=$DEVICE_CHECK_PY
elif [[ -x "$root/.venv/bin/python" ]]; then
  py=$root/.venv/bin/python
else
  py=python3
fi
exec "$py" "$root/benchmarks/device_check.py" "$@"
