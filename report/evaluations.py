"""Evaluation while training, read back from metrics.jsonl: each round once, at the
training time it was answered, and how long a run took to solve its evaluation seeds."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .results import Run

SOLVE_TARGET_S = 25 * 60
"""The median time to solve that the default configuration is held to."""


@dataclass
class Round:
    number: int
    training_s: float  # the run's training seconds when it was answered
    score_mean: float
    at_cap: int
    episodes: int
    max_steps: int

    @property
    def solved(self) -> bool:
        """Every episode of the round reached the cap."""
        return self.at_cap == self.episodes


def rounds(run: Run) -> list[Round]:
    """The run's answered rounds in order; every row repeats the newest, so each is taken
    from the first row that holds it."""
    times = np.array([r["time"] for r in run.metrics])
    out: list[Round] = []
    for row in run.metrics:
        number = row.get("eval_round")
        if number is None or (out and out[-1].number == number):
            continue
        out.append(Round(number, float(np.interp(row["eval_time"], times, run.wall)),
                         row["eval_score_mean"], row["eval_at_cap"], row["eval_episodes"],
                         row["eval_max_steps"]))
    return out


def time_to_solve(run: Run) -> float | None:
    """Training seconds to the first round with every episode at its cap (None: never)."""
    return next((r.training_s for r in rounds(run) if r.solved), None)


def table(runs: list[Run]) -> str:
    """Each run that evaluated while training: its rounds, its best, its time to solve."""
    evaluated = [(r, rounds(r)) for r in runs]
    evaluated = [(r, rs) for r, rs in evaluated if rs]
    if not evaluated:
        return "No run evaluated while training yet."
    rows = ["| run | seed | rounds | cap (steps) | best round: score mean, at the cap | time to "
            "solve (min) | greedy mean on seeds 1000-1019 (weights evaluated) |",
            "|---|---|---|---|---|---|---|"]
    solve_times = []
    for r, rs in evaluated:
        best = max(rs, key=lambda x: (x.score_mean, x.number))
        solved = time_to_solve(r)
        solve_times.append(np.inf if solved is None else solved)
        kept = "-"
        if r.evaluation:
            which = "best/" if str(r.evaluation.get("policy", "")).rstrip("/").endswith("best") \
                else "final weights"
            kept = f"{r.evaluation['score_mean']:,.0f} ({which})"
        rows.append(f"| {r.name} | {r.seed} | {len(rs)} | {rs[-1].max_steps:,} | "
                    f"{best.score_mean:,.0f}, {best.at_cap} of {best.episodes} | "
                    f"{'never' if solved is None else f'{solved / 60:.1f}'} | {kept} |")
    median = float(np.median(solve_times))
    verdict = ("never" if not np.isfinite(median) else f"{median / 60:.1f} min") + (
        f", within the target of {SOLVE_TARGET_S // 60} min" if median <= SOLVE_TARGET_S else
        f", over the target of {SOLVE_TARGET_S // 60} min")
    return "\n\n".join([
        "Greedy rounds played by an actor while the run trained (5 episodes from seeds "
        "2000-2004 by default); the time to solve is the training time to the first round "
        "with every episode at its cap. The kept agent is the best round's weights "
        "(`best/`), evaluated on the report's seeds.", "\n".join(rows),
        f"Median time to solve over {len(evaluated)} run(s): {verdict}."])
