#!/usr/bin/env bash
# The README's quick start as a new user runs it, timed: a fresh clone of this checkout's HEAD in a temporary
# directory, `make install` (venv, torch, the packages), then `make demo` (simulate, preprocess, train, evaluate),
# nothing reused. The demo's record (hypliloc.record: metrics, run.json with the machine and the precision,
# epochs.csv, config.toml, the seconds of both commands) is written to docs/runs/demo/LABEL of this checkout.
#
# Usage: bash examples/hypliloc/studies/fresh_demo.sh LABEL [VAR=VALUE ...]
#   LABEL      the record's directory name, e.g. amd-epyc-avx2 or xeon-amx
#   VAR=VALUE  environment for both commands, e.g. ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 (an AMX
#              machine running the kernels of an AVX2-only one); kept in the record's timings.json as "env"
# Environment: FRESH_DEMO_DIR (where the clone goes; default a new directory under /tmp, removed at the end unless
# KEEP=1).
set -euo pipefail
here=$(cd "$(dirname "$0")/../../.." && pwd)  # the repository root
if [ $# -lt 1 ] || [[ "$1" == -* ]] || [[ "$1" == */* ]]; then
  echo "error: usage: bash examples/hypliloc/studies/fresh_demo.sh LABEL [VAR=VALUE ...] (LABEL: a directory name, no '/')" >&2
  exit 2
fi
label=$1
shift
for assignment in "$@"; do
  if [[ ! "$assignment" =~ ^[A-Z_][A-Z0-9_]*=.*$ ]]; then
    echo "error: not an environment assignment: '$assignment' (want VAR=VALUE)" >&2
    exit 2
  fi
done
work=${FRESH_DEMO_DIR:-$(mktemp -d /tmp/fresh-demo.XXXXXX)}
git clone -q "$here" "$work/clone"
cd "$work/clone"
echo "fresh-demo: $(git rev-parse --short HEAD) in $work/clone; env: ${*:-none}" >&2

start=$SECONDS
env "$@" make install
install_s=$((SECONDS - start))
start=$SECONDS
env "$@" make demo
demo_s=$((SECONDS - start))
echo "fresh-demo: install ${install_s} s, demo ${demo_s} s, in all $((install_s + demo_s)) s" >&2

env_flags=()
for assignment in "$@"; do env_flags+=(--env "$assignment"); done
.venv/bin/python -m hypliloc.record --demo runs/demo --root . --out "$here/docs/runs/demo/$label" \
  --wall "install=$install_s" --wall "demo=$demo_s" "${env_flags[@]}"
if [ "${KEEP:-0}" != 1 ] && [ -z "${FRESH_DEMO_DIR:-}" ]; then rm -rf "$work"; fi
