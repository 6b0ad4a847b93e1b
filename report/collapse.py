"""The collapse after a long training episode, and its cause: what the replay held.

A run's replay is a FIFO of its newest transitions (``capacity`` of them) and its selector
uniform, so what it holds and samples after any episode follows from the lengths of the
episodes before it: each episode of length L put its transitions at steps 0 .. L-1 of an
episode in, in order. The game's speed at a step of an episode is measured from the
episodes themselves (each one's speed at its end, against its length). Both hold for runs of
one actor, as every run of ``results/`` is; a run of several interleaves its episodes, and
is left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .results import Run

LONG = 30_000
"""A training episode of this many steps or more is long."""
AFTER = 10
"""The episodes after the first long one whose median length is the collapse figure. One cut
short (an evaluation round asked for the actor, or the run stopped) counts only if it had
reached HOLDS steps by then: before, it says nothing of whether the agent would have."""
HOLDS = 5_000
"""No collapse: that median is at least this many steps."""


def speed_curve(episodes: list[dict]) -> np.ndarray:
    """The game's speed at each step of an episode (index: steps taken), up to the longest
    episode: the episodes' speeds at their ends against their lengths, made monotone (the
    game only speeds up) and held at the last value measured."""
    ends = sorted((e["length"], e["speed"]) for e in episodes if e.get("speed"))
    longest = max((e["length"] for e in episodes), default=0)
    if not ends:
        return np.full(longest + 1, np.nan)
    steps = np.array([s for s, _ in ends])
    speeds = np.maximum.accumulate(np.array([v for _, v in ends]))
    return np.interp(np.arange(longest + 1), steps, speeds)


def top_speed_step(curve: np.ndarray) -> int | None:
    """The first step at which the game runs at its top speed."""
    if not len(curve) or np.isnan(curve).all():
        return None
    return int(np.argmax(curve >= np.nanmax(curve) - 1e-6))


@dataclass
class Held:
    """What the replay held at one moment: its transitions' mean game speed, and the share
    of them from before the game reached its top speed (also the share sampled, uniform)."""

    transitions: int
    mean_speed: float
    below_top: float


def held_after(lengths: list[int], last: int, capacity: int, curve: np.ndarray,
               top: int) -> Held:
    """What a FIFO of ``capacity`` held once episode ``last`` (an index into ``lengths``)
    had ended: the newest steps of it and the episodes before it."""
    cumulative = np.concatenate([[0.0], np.cumsum(curve)])
    need, n, speed_sum, early = capacity, 0, 0.0, 0
    for length in reversed(lengths[:last + 1]):
        take = min(length, need)
        lo = length - take  # the episode's steps lo .. length-1 are held
        n += take
        speed_sum += cumulative[length] - cumulative[lo]
        early += max(0, min(length, top) - lo)
        need -= take
        if need == 0:
            break
    return Held(n, speed_sum / n if n else float("nan"), early / n if n else float("nan"))


@dataclass
class Collapse:
    """A run around its first long training episode."""

    index: int  # of the first long episode among the run's episodes
    length: int
    before: Held  # what the replay held as it began
    after: Held  # and as it ended
    next_lengths: list[int]  # up to AFTER episodes after it that tell (AFTER)

    @property
    def next_median(self) -> float | None:
        return float(np.median(self.next_lengths)) if self.next_lengths else None

    @property
    def holds(self) -> bool | None:
        """No collapse, where AFTER episodes followed it; None where fewer did."""
        if len(self.next_lengths) < AFTER:
            return None
        return self.next_median >= HOLDS


def capacity_of(run: Run) -> int | None:
    settings = run.sessions[0]["settings"] if run.sessions else {}
    return settings.get("replay", {}).get("capacity")


def actors_of(run: Run) -> int:
    return len({e.get("actor") for e in run.episodes})


def first_collapse(run: Run) -> Collapse | None:
    """The run around its first long training episode; None where it had none, or where it
    had several actors or no recorded capacity (then the replay cannot be told)."""
    capacity = capacity_of(run)
    if capacity is None or actors_of(run) != 1:
        return None
    lengths = [e["length"] for e in run.episodes]
    first = next((i for i, n in enumerate(lengths) if n >= LONG), None)
    if first is None:
        return None
    curve = speed_curve(run.episodes)
    top = top_speed_step(curve)
    if top is None:
        return None
    empty = Held(0, float("nan"), float("nan"))
    before = held_after(lengths, first - 1, capacity, curve, top) if first else empty
    return Collapse(first, lengths[first], before, held_after(lengths, first, capacity, curve, top),
                    [e["length"] for e in run.episodes[first + 1:]
                     if not e["truncated"] or e["length"] >= HOLDS][:AFTER])
