"""Learning that holds: the seeds of the default configuration that evaluated while training,
against the three targets they are held to, and the shipped agent chosen among them."""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cli.presets import DEFAULT
from proto.messages import Weights, decode
from proto.runs import BEST_AGENT, WEIGHTS_FILE

from . import collapse, evaluations
from .results import Run

SEEDS = 5
"""How many seeds the targets are judged over."""
KEPT_MEAN = 30_000
"""Every seed's kept agent: at least this greedy mean over the report's 20 seeded episodes."""
HOLDS_WORD = {True: "yes", False: "**no**", None: "-"}
AGENT_FILE = "agent.json"
"""Beside the shipped agent's weights: which run's kept agent it is, and by what chosen."""


def judged(runs: list[Run]) -> list[Run]:
    """The runs of the default configuration (nothing changed) that evaluated while training
    and whose kept agent was evaluated."""
    return [r for r in runs if r.preset == DEFAULT and not r.changes and r.evaluation
            and evaluations.rounds(r)]


@dataclass
class Seed:
    run: Run
    mean: float  # the kept agent's greedy mean on the report's seeds
    at_cap: int
    episodes: int
    solve_s: float | None
    after: collapse.Collapse | None

    @property
    def solved_in_time(self) -> bool:
        return self.solve_s is not None and self.solve_s <= evaluations.SOLVE_TARGET_S

    @property
    def holds(self) -> bool | None:
        """No collapse: the median of the episodes after the first long one (all of them,
        where fewer than collapse.AFTER followed in the run's time); None: none followed, or
        no long episode."""
        if self.after is None or not self.after.next_lengths:
            return None
        return self.after.next_median >= collapse.HOLDS


def seed_of(run: Run) -> Seed:
    ev = run.evaluation
    return Seed(run, float(ev["score_mean"]), int(ev["truncated"]), int(ev["episodes"]),
                evaluations.time_to_solve(run), collapse.first_collapse(run))


def _key(s: Seed) -> tuple:
    """Best first: the kept agent's greedy mean, then its episodes at the cap, then its best
    round while training, then the sooner solved."""
    best_round = max(r.score_mean for r in evaluations.rounds(s.run))
    return (s.mean, s.at_cap, best_round, -(s.solve_s if s.solve_s is not None else np.inf))


def choose(runs: list[Run]) -> Run | None:
    """The run whose kept agent is shipped: the best of the judged runs by its own
    evaluation (``_key``)."""
    seeds = [seed_of(r) for r in judged(runs)]
    return max(seeds, key=_key).run if seeds else None


def ship(run: Run) -> bool:
    """Copy ``run``'s kept agent, the weights its eval.json evaluated, into BEST_AGENT with an
    agent.json naming it. False where it holds them already; raises FileNotFoundError where
    its weights are not on this machine, ValueError where they are not the evaluated ones."""
    ev, dest = run.evaluation, BEST_AGENT
    shipped = dest / AGENT_FILE
    if shipped.is_file() and json.loads(shipped.read_text()).get("run") == run.name:
        return False
    source = Path(ev["policy"])
    weights = source / WEIGHTS_FILE if source.is_dir() else source
    if not weights.is_file():
        raise FileNotFoundError(f"{run.name}'s kept agent {weights} is not here: ship it on the "
                                "machine that trained it (its runs/ folder)")
    version = decode(weights.read_bytes(), Weights).version
    if version != ev["weights_version"]:
        raise ValueError(f"{weights} is v{version}, not the v{ev['weights_version']} that "
                         f"{run.name}'s eval.json evaluated: evaluate it again")
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(weights, dest / WEIGHTS_FILE)
    shipped.write_text(json.dumps({
        "run": run.name, "policy": ev["policy"], "weights_version": version,
        "score_mean": ev["score_mean"], "truncated": ev["truncated"], "episodes": ev["episodes"],
        "chosen_by": "the best greedy mean over seeds 1000-1019 among the default "
                     "configuration's seeds that evaluated while training"}, indent=1) + "\n")
    return True


def _limited_mean(s: Seed) -> str:
    """Where the kept agent's episodes that ended before the cap died."""
    died = [e for e in s.run.evaluation.get("results", []) if not e["truncated"]]
    if not died:
        return ""
    steps = [e["steps"] for e in died]
    what = sorted({e.get("obstacle") or "?" for e in died})
    return (f" ({len(died)} of {s.episodes} episodes ended before the cap, at steps {min(steps):,}-"
            f"{max(steps):,}, median {np.median(steps):,.0f}, on {', '.join(what)})")


def _limited_solve(s: Seed) -> str:
    """How far the run's rounds had got by the target time."""
    by = [r for r in evaluations.rounds(s.run) if r.training_s <= evaluations.SOLVE_TARGET_S]
    if not by:
        return " (no round answered by then)"
    best = max(by, key=lambda r: (r.at_cap, r.score_mean))
    return (f" (by {evaluations.SOLVE_TARGET_S // 60} min its best round had {best.at_cap} of "
            f"{best.episodes} at the cap, mean {best.score_mean:,.0f})")


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _minutes(seconds: float | None) -> str:
    return "never" if seconds is None else f"{seconds / 60:.1f}"


def table(runs: list[Run]) -> str:
    """The judged runs, a row each, then each target's verdict over them and the shipped agent."""
    seeds = [seed_of(r) for r in judged(runs)]
    if not seeds:
        return "No run of the default configuration has evaluated while training yet."
    rows = ["| run | seed | training (min) | kept agent: greedy mean, at the cap | time to solve "
            f"(min) | after the first long episode: next median steps (episodes) | no collapse |",
            "|---|---|---|---|---|---|---|"]
    for s in seeds:
        nxt = s.after.next_lengths if s.after else []
        after = f"{s.after.next_median:,.0f} ({len(nxt)})" if nxt else \
            ("no long episode" if s.after is None else "none followed")
        rows.append(f"| {s.run.name} | {s.run.seed} | {s.run.wall_s / 60:.1f} | {s.mean:,.0f}, "
                    f"{s.at_cap} of {s.episodes} | {_minutes(s.solve_s)} | {after} | "
                    f"{HOLDS_WORD[s.holds]} |")
    n = len(seeds)
    pending = f" ({SEEDS - n} of the {SEEDS} seeds still to run)" if n < SEEDS else ""
    weak = [s for s in seeds if s.mean < KEPT_MEAN]
    mean_line = (f"**Every kept agent at least {KEPT_MEAN:,}**: {n - len(weak)} of {_count(n, 'seed')}"
                 f"{pending}; {sum(s.at_cap == s.episodes for s in seeds)} of them played every "
                 "episode to the cap.")
    mean_line += "".join(f" {s.run.name}: short by {KEPT_MEAN - s.mean:,.0f}{_limited_mean(s)}."
                         for s in weak)
    times = [s.solve_s if s.solve_s is not None else np.inf for s in seeds]
    median = float(np.median(times))
    target = evaluations.SOLVE_TARGET_S
    solve_line = (f"**Median time to solve at most {target // 60} min**: "
                  f"{_minutes(median if np.isfinite(median) else None)} min over {_count(n, 'seed')}, "
                  + ("met" if median <= target else
                     f"missed by {_minutes(median - target) if np.isfinite(median) else 'all'} min")
                  + "." + "".join(f" {s.run.name}: {_minutes(s.solve_s)}{_limited_solve(s)}."
                                  for s in seeds if not s.solved_in_time))
    fell = [s for s in seeds if s.holds is False]
    told = [s for s in seeds if s.holds is not None]
    hold_line = (f"**No collapse** (next {collapse.AFTER} episodes' median at least "
                 f"{collapse.HOLDS:,} steps, or all that followed where fewer did): "
                 f"{len(told) - len(fell)} of {_count(len(told), 'run')} that had a long episode with "
                 "any after it." + "".join(
                     f" {s.run.name}: median {s.after.next_median:,.0f}, "
                     f"{collapse.HOLDS - s.after.next_median:,.0f} short." for s in fell))
    parts = ["The default `dino up` (one actor, the default preset, nothing changed), one seed at "
             "a time with nothing else running, at most 40 minutes of training each. The kept "
             "agent is the run's best evaluation round's weights (`best/`), evaluated on seeds "
             "1000-1019 with a cap of 30,000 steps.", "\n".join(rows), mean_line, solve_line,
             hold_line]
    shipped = BEST_AGENT / AGENT_FILE
    if shipped.is_file():
        info = json.loads(shipped.read_text())
        parts.append(f"The shipped agent (`dino eval --policy best`, `results/best/`) is "
                     f"{info['run']}'s kept agent, v{info['weights_version']}: "
                     f"{info['chosen_by']} (greedy mean {info['score_mean']:,.0f}, "
                     f"{info['truncated']} of {info['episodes']} at the cap).")
    return "\n\n".join(parts)
