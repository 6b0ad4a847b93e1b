#!/usr/bin/env bash
# The central host's side (router, replay shards, the learner on the GPU) against fleets of
# 8, 32 and 64 browserless actors on the same machine: the learner's updates/s at each, and
# the device --device auto picks. Ends with one JSON line; about 5 minutes.
#   bash scripts/gpu-fleet.sh [dino bench learner-fleet flags: --device cuda --seconds 40 ...]
#   bash scripts/gpu-fleet.sh --fetch-wheels [PYTHON_VERSION]   # here, before: into .wheels/
# A GPU machine may have torch and no network: what else the services import is installed
# from .wheels/, offline (carry .wheels/ with the working tree).
set -euo pipefail
cd "$(dirname "$0")/.."
WHEELS=.wheels
# What the router, the replay, the learner and the fleet actors import, besides torch.
NEEDS=(eclipse-zenoh==1.10.2 msgpack zstandard lz4 gymnasium tensorboard)
if [ "${1:-}" = --fetch-wheels ]; then
    version=${2:-$(python3 -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')}
    python3 -m pip download --quiet --dest "$WHEELS" --only-binary=:all: \
        --python-version "$version" --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 \
        --platform manylinux_2_17_x86_64 "${NEEDS[@]}" 'numpy<3'
    du -sh "$WHEELS"
    exit 0
fi
python=python3
[ -x .venv/bin/python ] && python=.venv/bin/python
if ! "$python" -c 'import zenoh, msgpack, zstandard, lz4, gymnasium, tensorboard' 2>/dev/null; then
    [ -d "$WHEELS" ] || { echo "gpu-fleet: python lacks ${NEEDS[*]}: run 'bash scripts/gpu-fleet.sh --fetch-wheels PYTHON_VERSION' where there is network, and carry $WHEELS/" >&2; exit 2; }
    "$python" -m pip install --quiet --no-index --find-links "$WHEELS" "${NEEDS[@]}"
fi
exec env PYTHONPATH="$PWD" "$python" -m bench.learner_fleet "$@"
