"""The pipeline benchmark's figures, pure logic: rates between the learner's metrics rows
and within a window, env steps/s from the actors' statuses, each distributed window's keep
of the baseline windows around it, and the medians the JSON line reports."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from .common import median

# What the benchmark measures, in the order of the JSON line's tables.
KINDS = ("solo", "baseline_pinned", "processes_pinned", "baseline", "processes",
         "no_training", "shipped", "compose")


class Figures(NamedTuple):
    """One span's (or window's) figures."""

    env_steps_per_s: float
    """env steps/s, all actors together"""
    updates_per_s: float
    """the learner's gradient steps per second"""
    steps_per_episode: float
    """env steps per episode ended (steps_per_episode())"""
    samples_per_insert: float | None = None
    """transitions the replay sampled per transition inserted; None without a replay"""
    batch_wait_fraction: float | None = None
    """the share of the time the learner waited for a batch; None without a replay"""


def steps_per_episode(steps: int, episodes: int) -> float:
    """The steps of a span over the episodes it ended (its steps when none ended): a reset
    is a round trip to the page of its own, so the layouts step alike only where their
    policies end episodes about as often."""
    return round(steps / max(episodes, 1), 1)


def rates_between_rows(start: dict, end: dict) -> Figures:
    """The Figures from metrics row ``start`` to row ``end`` (rows carry the learner's clock)."""
    span = end["time"] - start["time"]

    def grown(key: str) -> float:
        return end.get(key, 0) - start.get(key, 0)

    steps, inserted = end["env_steps"] - start["env_steps"], grown("transitions")
    return Figures(steps / span, grown("updates") / span,
                   steps_per_episode(steps, grown("episodes")),
                   grown("replay_sampled") / inserted if inserted > 0 else 0.0,
                   grown("batch_wait_s") / span)


def rates_within_window(rows: list[dict], since: float, until: float) -> Figures:
    """rates_between_rows() the first and the last of ``rows`` logged from ``since`` to
    ``until``."""
    inside = [r for r in rows if since <= r["time"] <= until]
    if len(inside) < 2:
        raise RuntimeError(f"the learner logged {len(inside)} row(s) from {since:.1f} to "
                           f"{until:.1f}: it is stuck, or its rows are further apart")
    return rates_between_rows(inside[0], inside[-1])


def env_steps_per_s_from_statuses(statuses: list[tuple[float, str, int]], n: int,
                                  since: float, until: float) -> float:
    """Env steps/s of ``n`` actors from ``since`` to ``until``: each actor's from the first
    to the last of its ``statuses`` (time received, actor, env steps) in that time, summed.
    Not from the learner's rows: each holds every actor's latest status and is written a
    little late (after a gradient step), so in a window that starts as the stack resumes
    the rows would miss part of a status interval."""
    per_actor: dict[str, list[tuple[float, int]]] = {}
    for received, actor, steps in statuses:
        if since <= received <= until:
            per_actor.setdefault(actor, []).append((received, steps))
    heard = [s for s in per_actor.values() if len(s) >= 2]
    if len(heard) < n:
        raise RuntimeError(f"{len(heard)} of {n} actors sent two statuses from {since:.1f} "
                           f"to {until:.1f}")
    return sum((s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0]) for s in heard)


def keeps_of_surrounding_baselines(baselines: list[float],
                                   distributed: list[float]) -> list[float]:
    """Each distributed window's figure over the mean of the baseline windows just before
    and just after it, for windows in the order baseline, distributed, baseline, ...
    baseline: a drift of the machine's speed that is steady over the three cancels."""
    if len(baselines) != len(distributed) + 1:
        raise ValueError(f"{len(distributed)} distributed windows need {len(distributed) + 1} "
                         f"baselines around them, not {len(baselines)}")
    return [round(d / ((before + after) / 2), 3)
            for d, before, after in zip(distributed, baselines, baselines[1:]) if before + after]


@dataclass
class PipelineResults:
    """Every span's Figures by kind and actor count, and each pinned distributed window's
    keep of the baseline windows around it, by figure and actor count."""

    spans: dict[str, dict[str, list[Figures]]] = field(
        default_factory=lambda: {kind: {} for kind in KINDS})
    keeps_per_cycle: dict[str, dict[str, list[float]]] = field(
        default_factory=lambda: {"env_steps": {}, "updates": {}})

    def add(self, kind: str, n: int, spans: list[Figures]) -> None:
        self.spans[kind][str(n)] = spans

    def add_pinned(self, n: int, baselines: list[Figures], distributed: list[Figures]) -> None:
        """The pinned windows, in the order interleaved_windows() ran them."""
        self.add("baseline_pinned", n, baselines)
        self.add("processes_pinned", n, distributed)
        for figure, name in (("env_steps", "env_steps_per_s"), ("updates", "updates_per_s")):
            self.keeps_per_cycle[figure][str(n)] = keeps_of_surrounding_baselines(
                [getattr(b, name) for b in baselines], [getattr(d, name) for d in distributed])

    def medians(self, name: str) -> dict[str, dict[str, float]]:
        """{kind: {actor count: the median of Figures field ``name``}} where each span has
        it; updates/s only where the learner updated at all."""
        out: dict[str, dict[str, float]] = {}
        for kind, per_n in self.spans.items():
            out[kind] = {}
            for n, spans in per_n.items():
                values = [getattr(s, name) for s in spans]
                if None not in values and (name != "updates_per_s" or any(values)):
                    out[kind][n] = median(values)
        return out

    def table(self, name: str) -> dict[str, dict[str, float] | None]:
        """medians() with None for a kind not measured."""
        return {kind: per_n or None for kind, per_n in self.medians(name).items()}

    def share(self, name: str, kind: str, base: str) -> dict[str, float]:
        """Each actor count's median of ``kind`` over that of ``base``."""
        medians = self.medians(name)
        return {n: round(v / medians[base][n], 3) for n, v in medians[kind].items()
                if medians[base].get(n)}

    def keeps_of_baseline(self) -> dict[str, dict[str, float]]:
        """The target: the median of each figure's keeps_per_cycle, to 3 places (rounded
        to 2, a median just under 0.9 would read 0.90)."""
        return {figure: {n: median(keeps, 3) for n, keeps in per_n.items()}
                for figure, per_n in self.keeps_per_cycle.items()}

    def summary(self, n: int) -> str:
        """A line of actor count ``n``'s figures, for the log."""
        kinds = [(kind, per_n[str(n)]) for kind, per_n in self.spans.items() if str(n) in per_n]
        parts = []
        for kind, spans in kinds:
            steps, updates = [s.env_steps_per_s for s in spans], [s.updates_per_s for s in spans]
            parts.append(f"{kind} {median(steps):.1f} steps/s {[round(x, 1) for x in steps]}"
                         + (f" ({median(updates):.1f} updates/s)" if any(updates) else ""))
        return (f"{n} actor(s): " + ", ".join(parts)
                + f"; pinned, each window keeps {self.keeps_per_cycle}")
