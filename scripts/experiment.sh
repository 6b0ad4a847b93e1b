#!/usr/bin/env bash
# One run of the results: train (or carry on) with dino up, evaluate its kept agent (the best
# evaluation round's weights, best/; the final weights of a run that evaluated none) on the
# 20 seeded episodes every run is judged on, keep what the report needs in results/, and
# regenerate the report (shipping the best default seed's kept agent as results/best).
#   bash scripts/experiment.sh RUN_ID [dino up flags...]
# Give a budget (--total-env-steps N or --duration-s S). A run whose checkpoint is there is
# continued (--resume), for what is left of its budget: S less the training time its
# metrics.jsonl already holds. The evaluation runs once the budget is spent.
set -euo pipefail
cd "$(dirname "$0")/.."
run=$1
shift
dino=.venv/bin/dino
metrics="runs/$run/metrics.jsonl"
# The budget: the flag's value, and how much of it the run's metrics already hold.
spent() {
    python3 - "$metrics" "$@" <<'PY'
import json, sys
path, args = sys.argv[1], sys.argv[2:]
rows = [json.loads(line) for line in open(path)] if __import__("os").path.exists(path) else []
for flag, done in (("--total-env-steps", rows[-1]["env_steps"] if rows else 0),
                   ("--duration-s", sum(r["window_s"] for r in rows))):
    if flag in args:
        print(flag, args[args.index(flag) + 1], done)
        break
else:
    print("none 0 0")
PY
}
read -r flag budget done < <(spent "$@")
args=("$@")
if [ -f "runs/$run/checkpoints/learner.pt" ]; then
    if [ "$flag" = --duration-s ]; then  # what is left of the training time
        left=$(python3 -c "print(max(0.0, $budget - $done))")
        for i in "${!args[@]}"; do [ "${args[$i]}" = --duration-s ] && args[$((i + 1))]=$left; done
    fi
    args=(--resume "${args[@]}")
fi
if python3 -c "import sys; sys.exit(0 if '$flag' == 'none' or $done < $budget - 30 else 1)"; then
    "$dino" up --run "$run" "${args[@]}"
fi
read -r flag budget done < <(spent "$@")
if python3 -c "import sys; sys.exit(0 if '$flag' != 'none' and $done < $budget - 30 else 1)"; then
    echo "experiment: $run stopped at $done of its $flag $budget; run this again to carry on"
    exit 0
fi
policy="runs/$run/checkpoints"
[ -f "runs/$run/best/weights.msgpack" ] && policy="runs/$run/best"
"$dino" eval --policy "$policy" --episodes 20 --seed 1000 --max-steps 30000 \
    --workers 2 --no-progress --out "runs/$run/eval.json"
mkdir -p "results/$run"
cp "runs/$run/metrics.jsonl" "runs/$run/episodes.jsonl" "runs/$run/run.json" \
    "runs/$run/eval.json" "results/$run/"
echo "experiment: $run kept in results/$run"
# The shipped agent is the best seed of the default configuration by its own evaluation.
"$dino" report results/ --readme README.md --ship
