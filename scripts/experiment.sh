#!/usr/bin/env bash
# One run of the results: train (or carry on) with dino up, evaluate its final weights on
# the 20 seeded episodes every run is judged on, and keep what the report needs in results/.
#   bash scripts/experiment.sh RUN_ID [dino up flags...]
# Give a budget (--total-env-steps N or --duration-s S). A run whose checkpoint is there is
# continued (--resume); the evaluation runs once the learner has reached --total-env-steps,
# or at once when the budget is --duration-s.
set -euo pipefail
cd "$(dirname "$0")/.."
run=$1
shift
dino=.venv/bin/dino
resume=()
[ -f "runs/$run/checkpoints/learner.pt" ] && resume=(--resume)
"$dino" up --run "$run" "${resume[@]}" "$@"

budget=$(python3 -c 'import sys; a = sys.argv[1:]; print(a[a.index("--total-env-steps") + 1] if "--total-env-steps" in a else 0)' "$@")
steps=$(tail -n 1 "runs/$run/metrics.jsonl" | python3 -c 'import json, sys; print(json.load(sys.stdin)["env_steps"])')
if [ "$budget" -gt 0 ] && [ "$steps" -lt "$budget" ]; then
    echo "experiment: $run stopped at $steps of $budget env steps; run this again to carry on"
    exit 0
fi
"$dino" eval --policy "runs/$run/checkpoints" --episodes 20 --seed 1000 --max-steps 30000 \
    --workers 2 --no-progress --out "runs/$run/eval.json"
mkdir -p "results/$run"
cp "runs/$run/metrics.jsonl" "runs/$run/episodes.jsonl" "runs/$run/run.json" \
    "runs/$run/eval.json" "results/$run/"
echo "experiment: $run kept in results/$run"
