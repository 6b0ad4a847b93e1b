"""``dino bench pipeline``: env steps/s of N actors and the learner's updates/s in the whole
distributed system, against the same work done in one place, measured in the same run.

solo         N actor loops at once, publishing nothing (the actor's env and epsilon-greedy
             chooser over the learner's default network, initial weights, epsilon 0.1).
baseline     the same N loops beside a plain in-process learner loop training flat out on a
             full local replay table: the system's work in one place (--unpinned).
processes    `dino router`, `dino replay` (no rate limit, the baseline table's capacity),
             `dino learner` and N `dino actor`: figures from the learner's metrics rows over
             spans of --seconds, once it trains and the replay's ring is written through
             (--unpinned; "distributed" in the JSON line).
no_training  the same, but the replay never serves a batch: what publishing, routing and
             inserting cost the actors alone.
pinned       baseline and processes up at once, each side on the same CPUs (the learner and
             the replay on the first, the actors on the others), run in turn in short
             windows, the other paused whole with SIGSTOP: a baseline window, then --cycles
             times a distributed and a baseline window. The baseline's actor loops play the
             stack's actors' newest weights and epsilon. Unpinned, the kernel shares the
             cores by session, differently in the two layouts, and the ratio measures that.
shipped      the replay's defaults (its rate limiter, its capacity), as `dino up` runs it.
compose      the same stack through docker compose (--scale actor=N), with --compose: the
             images must build and an engine answer (DOCKER_HOST, else podman's API).

Each figure is the median of --rounds spans (of the windows, when pinned). The target,
``keeps_of_baseline``: the median over the pinned distributed windows of each one's figure
over the mean of the baseline windows around it, env steps/s and updates/s both >= 0.9.
Today's figures: docs/benchmarks.md, "`dino bench pipeline`"; past runs: docs/benchmarks-log.md.
The final line is JSON.
"""
from __future__ import annotations

import argparse
import sys

from .baseline_loops import EPSILON, measure_loops
from .common import emit
from .compose_stack import Compose, measure_compose
from .pinned_windows import BASELINE_WINDOW_S, SETTLE_S, STACK_WINDOW_S, interleaved_windows
from .pipeline_figures import PipelineResults
from .placement import role_cpus
from .service_stack import measure_stack


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench pipeline", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actors", default="1,2,4", help="actor counts, comma-separated")
    parser.add_argument("--rounds", type=int, default=3, help="spans measured per figure")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of one span")
    parser.add_argument("--warmup-timeout-s", type=float, default=60.0,
                        help="longest wait for the learner to start training before measuring")
    parser.add_argument("--cycles", type=int, default=30,
                        help="pinned distributed windows, each between two baseline windows: "
                             "the target is the median of each one's ratio to the two")
    parser.add_argument("--unpinned", action="store_true",
                        help="measure both layouts unpinned too (the kernel's own split)")
    parser.add_argument("--compose", action="store_true", help="measure the compose stack too")
    args = parser.parse_args(argv)
    counts = [int(a) for a in args.actors.split(",")]
    r, s, w = args.rounds, args.seconds, args.warmup_timeout_s

    compose = None
    if args.compose:
        compose = Compose()
        print("bench pipeline: building the images (cached after the first time)", file=sys.stderr)
        compose.build()
    results = PipelineResults()
    try:
        for n in counts:
            results.add("solo", n, measure_loops(n, r, s))
            results.add_pinned(n, *interleaved_windows(n, args.cycles, w))
            if args.unpinned:
                results.add("baseline", n, measure_loops(n, r, s, learner=True))
                results.add("processes", n, measure_stack(n, r, s, w))
            results.add("no_training", n, measure_stack(n, r, s, w, training=False))
            results.add("shipped", n, measure_stack(n, r, s, w, shipped=True))
            if compose is not None:
                results.add("compose", n, measure_compose(compose, n, r, s, w))
            print(f"bench pipeline: {results.summary(n)}", file=sys.stderr)
    finally:
        if compose is not None:
            compose.close()

    steps = results.medians("env_steps_per_s")
    emit({"bench": "pipeline", "unit": "env steps/s, all actors together; updates/s of the learner",
          "rounds": args.rounds, "seconds": args.seconds,
          # What the actor loops act with: solo and the unpinned baseline the network's
          # initial weights and EPSILON, the pinned baseline what the stack's actors do.
          "epsilon": EPSILON, "baseline_pinned_acts_with": "the stack's actors' newest "
                                                           "weights and epsilon",
          "cycles": args.cycles, "window_s": {"baseline": BASELINE_WINDOW_S,
                                              "distributed": STACK_WINDOW_S, "settle": SETTLE_S},
          "env_steps_per_s": results.table("env_steps_per_s"),
          "updates_per_s": results.table("updates_per_s"),
          "samples_per_insert": results.table("samples_per_insert"),
          # Near 0, the learner's gradient steps (its CPU) bound its updates; else batches
          # or the rate limiter did.
          "learner_batch_wait_fraction": results.table("batch_wait_fraction"),
          # The layouts' policies differ (the distributed actors' weights are the learner's,
          # changing), and so may their resets per step.
          "env_steps_per_episode": results.table("steps_per_episode"),
          # The target: the distributed system keeps >= 90% of the same work done in one
          # place on the same machine, env steps and updates both, each side on the same CPUs.
          "keeps_of_baseline": results.keeps_of_baseline(),
          "keeps_of_baseline_per_cycle": results.keeps_per_cycle,
          "keeps_of_baseline_unpinned": {
              "env_steps": results.share("env_steps_per_s", "processes", "baseline"),
              "updates": results.share("updates_per_s", "processes", "baseline")},
          "pinned_cpus": {k: sorted(v) for k, v in role_cpus(True).items() if v},
          "keeps_of_solo_actors": {k: results.share("env_steps_per_s", k, "solo")
                                   for k in ("processes", "no_training", "compose") if steps[k]},
          "target_keeps": 0.9})
    return 0


if __name__ == "__main__":
    sys.exit(main())
