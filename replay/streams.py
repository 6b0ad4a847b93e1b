"""Each actor's stream of chunks: sequence checks across its incarnations, and their counts."""
from __future__ import annotations

import time


class ActorStream:
    """Sequence bookkeeping of one actor id's chunks, across its incarnations.

    Each incarnation (one actor process) numbers its chunks from 0; a newer incarnation
    starts a new stream, and chunks of an older one that arrive after it are late.
    """

    MAX_MISSING = 1024
    COUNTERS = ("chunks", "lost", "duplicated", "out_of_order", "restarts")

    def __init__(self) -> None:
        self.incarnation = 0  # none seen yet: an actor's incarnations are larger
        self.last_seq = -1
        self.chunks = 0
        self.lost = 0
        self.duplicated = 0
        self.out_of_order = 0
        self.restarts = 0
        self.policy_version = 0
        self.missing: set[int] = set()
        self.seen = time.monotonic()  # when its last chunk arrived

    def accept(self, incarnation: int, seq: int) -> bool | None:
        """True: follows the previous chunk; False: starts a stream (a new incarnation) or
        follows a gap; None: drop it (late or repeated)."""
        self.seen = time.monotonic()
        if incarnation < self.incarnation:
            self.out_of_order += 1  # a departed process's chunk, after its successor's
            return None
        new_life = incarnation > self.incarnation
        if new_life:
            self.restarts += self.chunks > 0
            self.incarnation, self.last_seq = incarnation, -1
            self.missing.clear()
        if seq <= self.last_seq:
            if seq in self.missing:  # counted lost when the gap was seen; it came late
                self.missing.discard(seq)
                self.lost -= 1
                self.out_of_order += 1
            else:
                self.duplicated += 1
            return None
        gap = seq - self.last_seq - 1  # each incarnation's first chunk is seq 0
        if gap and len(self.missing) + gap <= self.MAX_MISSING:
            self.missing.update(range(self.last_seq + 1, seq))
        self.lost += gap
        self.last_seq = seq
        self.chunks += 1
        return gap == 0 and not new_life

    def as_dict(self) -> dict:
        return {"chunks": self.chunks, "lost": self.lost, "duplicated": self.duplicated,
                "out_of_order": self.out_of_order, "restarts": self.restarts,
                "policy_version": self.policy_version, "incarnation": self.incarnation,
                "last_seq": self.last_seq}

    @classmethod
    def from_dict(cls, d: dict) -> "ActorStream":
        s = cls()
        for name, value in d.items():
            setattr(s, name, value)
        return s


class Streams:
    """Every actor id's stream, as the replay has heard them."""

    def __init__(self, state: dict | None = None) -> None:
        self.by_actor = {k: ActorStream.from_dict(v) for k, v in (state or {}).items()}

    def accept(self, actor: str, incarnation: int, seq: int, policy_version: int) -> bool | None:
        """``ActorStream.accept`` for the actor's stream (made at its first chunk); a chunk
        taken records the policy version it was played with."""
        stream = self.by_actor.setdefault(actor, ActorStream())
        continues = stream.accept(incarnation, seq)
        if continues is not None:
            stream.policy_version = policy_version
        return continues

    def recent(self, within_s: float) -> dict[str, dict]:
        """The streams heard from in the last ``within_s`` seconds."""
        since = time.monotonic() - within_s
        return {k: s.as_dict() for k, s in self.by_actor.items() if s.seen >= since}

    def totals(self) -> dict[str, int]:
        """Each counter summed over every stream ever seen."""
        return {c: sum(getattr(s, c) for s in self.by_actor.values())
                for c in ActorStream.COUNTERS}

    def state(self) -> dict[str, dict]:
        return {k: s.as_dict() for k, s in self.by_actor.items()}
