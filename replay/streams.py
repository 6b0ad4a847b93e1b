"""Each actor's stream of chunks: sequence checks across its incarnations, their counts, and
what the replay acknowledges of them."""
from __future__ import annotations

import enum
import time

EVERY = 2**63 - 1  # a seq past any chunk's: everything below it


class Take(enum.Enum):
    """What the replay does with a chunk."""

    CONTINUES = "continues"  # stored: its first step follows the stream's newest frame
    STARTS = "starts"  # stored: a new incarnation or a gap before it
    FILLS = "fills"  # stored: a skipped chunk that came late; the stream's newest stays
    DROP = "drop"  # not stored: held already, or of a departed incarnation


class ActorStream:
    """Sequence bookkeeping of one actor id's chunks, across its incarnations.

    Each incarnation (one actor process) numbers its chunks from 0; a newer incarnation
    starts a new stream, and chunks of an older one that arrive after it are late. Each
    (incarnation, seq) is stored once: a chunk sent again (``resent``) that is held already
    is counted ``resent``, one not flagged so ``duplicated``.
    """

    MAX_MISSING = 1024
    COUNTERS = ("chunks", "lost", "duplicated", "resent", "recovered", "out_of_order", "restarts")

    def __init__(self) -> None:
        self.incarnation = 0  # none seen yet: an actor's incarnations are larger
        self.last_seq = -1
        self.chunks = 0
        self.lost = 0
        self.duplicated = 0
        self.resent = 0  # resent chunks held already: dropped
        self.recovered = 0  # resent chunks it did not hold: stored
        self.out_of_order = 0
        self.restarts = 0
        self.policy_version = 0
        self.missing: set[int] = set()
        # Per log flush not yet durable: the lowest seq of the incarnation stored in it.
        self.pending: dict[int, int] = {}
        self.seen = time.monotonic()  # when its last chunk arrived

    def accept(self, incarnation: int, seq: int, resent: bool = False, flush: int = 0,
               durable: int = 0) -> Take:
        """What to do with a chunk; ``flush``: the log flush it will be written in, where
        every flush up to ``durable`` is on disk."""
        self.seen = time.monotonic()
        if incarnation < self.incarnation:
            self.out_of_order += 1  # a departed process's chunk, after its successor's
            return Take.DROP
        new_life = incarnation > self.incarnation
        if new_life:
            self.restarts += self.chunks > 0
            self.incarnation, self.last_seq = incarnation, -1
            self.missing.clear()
            self.pending.clear()
        if seq <= self.last_seq:
            if seq not in self.missing:
                if resent:
                    self.resent += 1
                else:
                    self.duplicated += 1
                return Take.DROP
            # Counted lost when the gap was seen; it came late, and is stored on its own.
            self.missing.discard(seq)
            self.lost -= 1
            if resent:
                self.recovered += 1
            else:
                self.out_of_order += 1
            take = Take.FILLS
        else:
            gap = seq - self.last_seq - 1  # each incarnation's first chunk is seq 0
            if gap and len(self.missing) + gap <= self.MAX_MISSING:
                self.missing.update(range(self.last_seq + 1, seq))
            self.lost += gap
            self.last_seq = seq
            self.recovered += resent
            take = Take.CONTINUES if gap == 0 and not new_life else Take.STARTS
        self.chunks += 1
        self._written(durable)
        self.pending[flush] = min(seq, self.pending.get(flush, seq))
        return take

    def received(self, incarnation: int, oldest: int) -> int:
        """The first seq from ``oldest`` on of ``incarnation`` that has not come."""
        if incarnation < self.incarnation:
            return EVERY  # a departed process: none of its chunks will be taken
        if incarnation > self.incarnation:
            return oldest
        gaps = [m for m in self.missing if m >= oldest]
        return min(gaps) if gaps else max(oldest, self.last_seq + 1)

    def held(self, incarnation: int, oldest: int, durable: int) -> int:
        """The first seq from ``oldest`` on of ``incarnation`` not held for good, where every
        log flush up to ``durable`` is on disk."""
        received = self.received(incarnation, oldest)
        self._written(durable)
        if incarnation != self.incarnation or not self.pending:
            return received
        return max(oldest, min(received, *self.pending.values()))

    def _written(self, durable: int) -> None:
        """Every flush up to ``durable`` is on disk: its chunks are pending no longer."""
        for flush in [f for f in self.pending if f <= durable]:
            del self.pending[flush]

    def as_dict(self) -> dict:
        return {**{c: getattr(self, c) for c in self.COUNTERS},
                "policy_version": self.policy_version, "incarnation": self.incarnation,
                "last_seq": self.last_seq}

    def state(self) -> dict:
        """What a snapshot keeps: ``as_dict`` and the seqs still missing."""
        return {**self.as_dict(), "missing": sorted(self.missing)}

    @classmethod
    def from_state(cls, d: dict) -> "ActorStream":
        s = cls()
        for name, value in d.items():
            setattr(s, name, set(value) if name == "missing" else value)
        return s


class Streams:
    """Every actor id's stream, as the replay has heard them."""

    def __init__(self, state: dict | None = None) -> None:
        self.by_actor = {k: ActorStream.from_state(v) for k, v in (state or {}).items()}

    def accept(self, actor: str, incarnation: int, seq: int, policy_version: int,
               resent: bool = False, flush: int = 0, durable: int = 0) -> Take:
        """``ActorStream.accept`` for the actor's stream (made at its first chunk); a chunk
        taken records the policy version it was played with."""
        stream = self.by_actor.setdefault(actor, ActorStream())
        take = stream.accept(incarnation, seq, resent, flush, durable)
        if take is not Take.DROP:
            stream.policy_version = policy_version
        return take

    def acknowledge(self, actor: str, incarnation: int, oldest: int,
                    durable: int) -> tuple[int, int]:
        """(received, held) of ``actor``'s chunks of ``incarnation`` from ``oldest`` on."""
        stream = self.by_actor.get(actor)
        if stream is None:
            return oldest, oldest
        return stream.received(incarnation, oldest), stream.held(incarnation, oldest, durable)

    def recent(self, within_s: float) -> dict[str, dict]:
        """The streams heard from in the last ``within_s`` seconds."""
        since = time.monotonic() - within_s
        return {k: s.as_dict() for k, s in self.by_actor.items() if s.seen >= since}

    def totals(self) -> dict[str, int]:
        """Each counter summed over every stream ever seen."""
        return {c: sum(getattr(s, c) for s in self.by_actor.values())
                for c in ActorStream.COUNTERS}

    def state(self) -> dict[str, dict]:
        return {k: s.state() for k, s in self.by_actor.items()}
