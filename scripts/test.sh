#!/usr/bin/env bash
# Sets everything up, then runs the whole test suite (pytest's exit status is ours:
# 5, no test collected, fails the run like any other failure).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
