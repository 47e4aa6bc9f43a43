#!/usr/bin/env bash
# dualtrain's one entry point for a fresh machine: sets up .venv on first use, then runs.
#   ./run.sh test           the test suite (what CI runs; in the repository's folder)
#   ./run.sh reproduce      the main job: the paper's scenarios, table and figures
#   ./run.sh <subcommand>   any other `dualtrain` subcommand, e.g. ./run.sh assess FILE
# Commands run in the folder you call it from (your files, your outputs); the environment is the repository's.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
VENV=${DUALTRAIN_VENV:-.venv}
case "$VENV" in /*) ;; *) VENV="$ROOT/$VENV" ;; esac
PY=${PYTHON:-python3}

setup() (
  cd "$ROOT"
  if [ ! -x "$VENV/bin/python" ] || [ ! -f "$VENV/.dualtrain-installed" ] || [ pyproject.toml -nt "$VENV/.dualtrain-installed" ]; then
    echo "setting up $VENV (first run only)..." >&2
    "$PY" -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --upgrade pip >/dev/null
    # torch first, pinned to the CPU build, so nothing can pull a CUDA build
    "$VENV/bin/python" -m pip install --quiet -c constraints.txt "torch==2.13.0"
    "$VENV/bin/python" -m pip install --quiet -c constraints.txt -e ".[dev,cluster,dashboard]"
    "$VENV/bin/dualtrain" station --build >/dev/null  # dualtrain-station, the C loop (station/build/)
    touch "$VENV/.dualtrain-installed"
  elif [ -n "$(find station kernels setup.py -newer "$VENV/.dualtrain-installed" \( -name '*.c' -o -name '*.h' -o -name '*.py' \) 2>/dev/null)" ]; then
    echo "rebuilding the compiled extensions (station/ or kernels/ changed)..." >&2
    "$VENV/bin/python" -m pip install --quiet --no-deps -c constraints.txt -e . >/dev/null
    "$VENV/bin/dualtrain" station --build >/dev/null
    touch "$VENV/.dualtrain-installed"
  fi
)

cmd=${1:-help}
[ $# -gt 0 ] && shift
setup
case "$cmd" in
  test)
    cd "$ROOT"
    # two workers (pytest-xdist; fewer on a one-core machine), a group such as the Ray module's kept on one
    exec "$VENV/bin/python" -m pytest -q -n auto --maxprocesses 2 --dist loadgroup "$@"
    ;;
  help|-h|--help)
    "$VENV/bin/dualtrain" --help
    echo
    echo "run.sh also runs the test suite: run.sh test [pytest options] (in the repository's folder);"
    echo "every other command runs in the folder you call it from."
    ;;
  *)
    exec "$VENV/bin/dualtrain" "$cmd" "$@"
    ;;
esac
