"""Zenoh key expressions, all namespaced by run id: ``dino/<run>/...``."""
from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

ROOT = "dino"
_NUMBERED = re.compile(r"(\d+)$")


def _check_segment(value: str, what: str) -> str:
    if not value or any(c in value for c in "/*$?#"):
        raise ValueError(f"{what} {value!r} must be non-empty and free of / * $ ? #")
    return value


def shard_of(actor: str, shards: int) -> int:
    """The replay shard an actor's chunks go to: the number its id ends in (``actor-7``),
    else the CRC-32 of its id, modulo the number of shards."""
    numbered = _NUMBERED.search(actor)
    return (int(numbered.group(1)) if numbered else zlib.crc32(actor.encode())) % shards


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run; those of the replay are of one of its shards."""

    run: str
    shard: int | None = 0
    """The replay shard whose keys ``transitions`` ... ``replay_stats`` name (None: every
    shard's, a wildcard for subscriptions and access control)."""

    def __post_init__(self) -> None:
        _check_segment(self.run, "run id")
        if self.shard is not None and (isinstance(self.shard, bool) or self.shard < 0):
            raise ValueError(f"replay shard {self.shard!r} must be an int >= 0")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run}"

    @property
    def replay(self) -> str:
        """The shard's own keys start here."""
        return f"{self.prefix}/replay/{'*' if self.shard is None else self.shard}"

    def of_shard(self, shard: int | None) -> "Keys":
        return Keys(self.run, shard)

    # actor -> replay
    def transitions(self, actor: str) -> str:
        return f"{self.replay}/transitions/{_check_segment(actor, 'actor id')}"

    @property
    def all_transitions(self) -> str:
        return f"{self.replay}/transitions/*"

    # actor -> learner
    def episodes(self, actor: str) -> str:
        return f"{self.prefix}/episodes/{_check_segment(actor, 'actor id')}"

    @property
    def all_episodes(self) -> str:
        return f"{self.prefix}/episodes/*"

    def actor_status(self, actor: str) -> str:
        return f"{self.prefix}/actor_status/{_check_segment(actor, 'actor id')}"

    @property
    def all_actor_status(self) -> str:
        return f"{self.prefix}/actor_status/*"

    # learner <-> one actor: evaluation while training
    def evaluate(self, actor: str) -> str:
        return f"{self.prefix}/evaluate/{_check_segment(actor, 'actor id')}"

    @property
    def all_evaluate(self) -> str:
        return f"{self.prefix}/evaluate/*"

    def evaluations(self, actor: str) -> str:
        return f"{self.prefix}/evaluations/{_check_segment(actor, 'actor id')}"

    @property
    def all_evaluations(self) -> str:
        return f"{self.prefix}/evaluations/*"

    # learner <-> replay
    @property
    def sample(self) -> str:
        return f"{self.replay}/sample"

    @property
    def priorities(self) -> str:
        return f"{self.replay}/priorities"

    # actor <-> replay: the rate limiter's credit
    @property
    def credit(self) -> str:
        return f"{self.replay}/credit"

    @property
    def replay_stats(self) -> str:
        return f"{self.replay}/stats"

    # learner -> actors
    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights/broadcast"

    @property
    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    @property
    def progress(self) -> str:
        return f"{self.prefix}/learner/progress"

    # liveliness tokens: one per running service instance
    def alive(self, role: str, name: str) -> str:
        return f"{self.prefix}/alive/{_check_segment(role, 'role')}/{_check_segment(name, 'name')}"

    def all_alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{_check_segment(role, 'role')}/*"
