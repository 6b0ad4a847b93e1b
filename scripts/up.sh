#!/usr/bin/env bash
# Sets everything up, then runs the whole system on this machine: dino up [flags].
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/dino up "$@"
