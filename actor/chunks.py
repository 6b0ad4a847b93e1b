"""An actor's experience on its way to the replay: chunks of steps, each published once
the replay's rate limiter grants it (back-pressure, never dropped data), kept until the
replay acknowledges that it holds it, and sent again where the replay lacks it."""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable

import numpy as np
import zenoh

from proto.keys import Keys
from proto.messages import (FRAME_H, FRAME_W, Credit, CreditRequest, TransitionChunk, WireError,
                            decode, encode, pack, wire)
from proto.transport import reliable_publisher


class _Chunk:
    """The steps not yet published."""

    def __init__(self, capacity: int) -> None:
        self.frames = np.zeros((capacity, FRAME_H, FRAME_W), np.uint8)
        self.first = np.zeros(capacity, np.uint8)
        self.actions = np.zeros(capacity, np.uint8)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminals = np.zeros(capacity, np.uint8)
        self.epsilons = np.zeros(capacity, np.float32)
        self.n = 0

    def add(self, frame, first, action, reward, terminal, epsilon) -> None:
        i = self.n
        self.frames[i], self.first[i], self.actions[i] = frame, first, action
        self.rewards[i], self.terminals[i], self.epsilons[i] = reward, terminal, epsilon
        self.n += 1

    def full(self) -> bool:
        return self.n == len(self.first)

    def steps(self) -> int:
        """Its env steps: the steps but reset frames."""
        return self.n - int(self.first[:self.n].sum())

    def take(self, actor: str, incarnation: int, seq: int, policy_version: int) -> TransitionChunk:
        n, self.n = self.n, 0
        return TransitionChunk(actor, incarnation, seq, policy_version, self.frames[:n].copy(),
                               self.first[:n].copy(), self.actions[:n].copy(),
                               self.rewards[:n].copy(), self.terminals[:n].copy(),
                               self.epsilons[:n].copy())


RESEND_AFTER_S = 1.0
"""A chunk the replay says it lacks is sent again only if its last send is this old, or 4
credit round trips (the slowest of the last 16) where that is longer: the answer to the
question asked right after a put can overtake that put on its way through a busy replay's
threads, and would otherwise have every chunk sent twice."""


class Unacked:
    """The chunks published that the replay has not acknowledged, oldest first, as their
    wire maps (the frames compressed), within ``limit`` bytes: past it the oldest are given
    up, and counted."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        # [seq, wire map, payload bytes, time.monotonic() of its last send]
        self._kept: deque[list] = deque()
        self.bytes = 0
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._kept)

    def oldest(self, next_seq: int) -> int:
        """The oldest seq kept, ``next_seq`` when none is."""
        return self._kept[0][0] if self._kept else next_seq

    def keep(self, seq: int, chunk: dict, size: int) -> None:
        if self.limit <= 0:
            return  # none kept: none resent
        self._kept.append([seq, chunk, size, time.monotonic()])
        self.bytes += size
        while self.bytes > self.limit:
            self._forget_oldest()
            self.dropped += 1

    def forget_below(self, seq: int) -> None:
        """The replay holds every chunk below ``seq``."""
        while self._kept and self._kept[0][0] < seq:
            self._forget_oldest()

    def _forget_oldest(self) -> None:
        self.bytes -= self._kept.popleft()[2]

    def due(self, seq: int, after_s: float) -> list[dict]:
        """The wire maps of the chunks kept from ``seq`` on, oldest first, last sent at least
        ``after_s`` ago; each is taken as sent again now."""
        now, due = time.monotonic(), []
        for kept in self._kept:
            if kept[0] >= seq and now - kept[3] >= after_s:
                kept[3] = now
                due.append(kept[1])
        return due


class InsertCredit:
    """Asks the replay's rate limiter before each chunk: back-pressure, never dropped data.

    The question for the next chunk goes out as soon as the last one is published (``ask``),
    so its answer is usually back before the chunk is full: the game waits on a round trip
    to the replay only when the limiter refuses.
    """

    RETRY_S = 0.01

    def __init__(self, session: zenoh.Session, keys: Keys, actor_id: str,
                 incarnation: int = 0) -> None:
        self._querier = session.declare_querier(keys.credit, timeout=2.0)
        self._actor, self.incarnation = actor_id, incarnation
        self._asked = None  # the replies to the question sent ahead
        self._asked_at = 0.0
        self._round_trips: deque[float] = deque(maxlen=16)
        self._waited_s = 0.0
        self._since: float | None = None

    @property
    def waited_s(self) -> float:
        """Seconds spent waiting so far, the current wait included."""
        since = self._since
        return self._waited_s + (time.monotonic() - since if since is not None else 0.0)

    def ask(self, steps: int, oldest: int = 0) -> None:
        """Send the question for a chunk of up to ``steps`` steps, and for the seqs from
        ``oldest`` on that the replay holds; the answer comes later."""
        request = CreditRequest(self._actor, steps, self.incarnation, oldest)
        self._asked = self._querier.get(payload=encode(request))
        self._asked_at = time.monotonic()

    @property
    def resend_after_s(self) -> float:
        """How old a chunk's last send must be before it is sent again (RESEND_AFTER_S)."""
        return max(RESEND_AFTER_S, 4 * max(self._round_trips, default=0.0))

    def answer(self) -> Credit | None:
        """The replay's answer to the question sent ahead (None: no replay answered).
        Puts and queries share one link and one priority, in order: the answer tells of
        everything published before the question."""
        replies, self._asked = self._asked, None
        answer = None
        for reply in replies or ():
            if reply.ok is not None:
                try:
                    answer = decode(reply.ok.payload, Credit)
                except WireError:
                    pass
        if answer is not None:
            self._round_trips.append(time.monotonic() - self._asked_at)
        return answer

    def wait(self, steps: int, oldest: Callable[[], int], stop: threading.Event,
             heard: Callable[[Credit], None]) -> None:
        """Return once the replay grants ``steps`` steps (or ``stop`` is set); ``heard``
        takes each answer, ``oldest()`` the seq to ask about from."""
        self._since = time.monotonic()
        while not stop.is_set():
            if self._asked is None:
                self.ask(steps, oldest())
            answer = self.answer()
            if answer is not None:
                heard(answer)
                if answer.granted:
                    break
            # Refused, or no replay to ask: hold the chunk (and the game) and ask again.
            stop.wait(self.RETRY_S if answer is not None else 0.5)
        self._waited_s += time.monotonic() - self._since
        self._since = None


class ChunkStream:
    """One actor process's steps, published as chunks under its id, incarnation and seq.

    A chunk goes when it is full or when ``flush`` is called (an episode's end), once
    ``credit`` grants it (``credit=None``: no rate limiter to ask, and no acknowledgement).
    Each credit answer says which chunks the replay holds, forgotten then, and from which
    on it lacks some (lost in transit, or in a replay's crash), sent again at once, in order,
    before the next chunk. ``keep_bytes``: the most bytes of chunks kept until acknowledged;
    ``resend_after_s``: how old a lacking chunk's last send must be (None: the credit's).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, actor_id: str, chunk_steps: int,
                 policy_version: Callable[[], int], credit: InsertCredit | None,
                 stop: threading.Event, keep_bytes: int = 0,
                 resend_after_s: float | None = None) -> None:
        self._pub = reliable_publisher(session, keys.transitions(actor_id))
        self._chunk = _Chunk(chunk_steps)
        self._actor, self._steps = actor_id, chunk_steps
        self._version, self._credit, self._stop = policy_version, credit, stop
        # This process's life: a restart under the same id is a new stream, never a duplicate.
        self.incarnation = time.time_ns()
        self.seq = 0
        self.sent = 0  # frames published
        self.resent = 0  # chunks sent again
        self.unacked = Unacked(keep_bytes if credit is not None else 0)
        self._resend_after_s = resend_after_s
        if credit is not None:
            credit.incarnation = self.incarnation
            credit.ask(chunk_steps, self.seq)

    def unsent(self) -> int:
        """Env steps played and not yet published."""
        return self._chunk.steps()

    def matching(self) -> bool:
        """Whether a subscriber (the replay) is there to receive the chunks."""
        return self._pub.matching_status.matching

    def add(self, frame, first, action, reward, terminal, epsilon) -> None:
        self._chunk.add(frame, first, action, reward, terminal, epsilon)
        if self._chunk.full():
            self.flush()

    def flush(self) -> None:
        n = self._chunk.n
        if not n:
            return
        if self._credit is not None:
            self._credit.wait(n, lambda: self.unacked.oldest(self.seq), self._stop, self._heard)
        chunk = wire(self._chunk.take(self._actor, self.incarnation, self.seq, self._version()))
        payload = pack(chunk)
        self._pub.put(payload)
        self.unacked.keep(self.seq, chunk, len(payload))
        self.seq += 1
        self.sent += n
        if self._credit is not None:
            self._credit.ask(self._steps, self.unacked.oldest(self.seq))

    def _heard(self, answer: Credit) -> None:
        """Forget what the replay holds, and send again what it has not received."""
        self.unacked.forget_below(answer.held)
        if answer.received < self.seq:
            after_s = (self._credit.resend_after_s if self._resend_after_s is None
                       else self._resend_after_s)
            for chunk in self.unacked.due(answer.received, after_s):
                self._pub.put(pack({**chunk, "resent": True}))
                self.resent += 1

    def close(self, wait_s: float = 3.0) -> None:
        """Publish what is left and wait until the replay has it all, and up to ``wait_s``
        until it holds it all (sending again what it lacks)."""
        self.flush()
        if self._credit is None:
            return
        deadline = time.monotonic() + wait_s
        while True:
            answer = self._credit.answer()  # to the question asked after the last put
            if answer is not None:
                self._heard(answer)
            if not self.unacked or time.monotonic() >= deadline:
                return
            time.sleep(0.05)
            self._credit.ask(1, self.unacked.oldest(self.seq))
