"""An actor's experience on its way to the replay: chunks of steps, each published once
the replay's rate limiter grants it (back-pressure, never dropped data)."""
from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np
import zenoh

from proto.keys import Keys
from proto.messages import (FRAME_H, FRAME_W, Credit, CreditRequest, TransitionChunk, WireError,
                            decode, encode)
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

    def take(self, actor: str, incarnation: int, seq: int, policy_version: int) -> TransitionChunk:
        n, self.n = self.n, 0
        return TransitionChunk(actor, incarnation, seq, policy_version, self.frames[:n].copy(),
                               self.first[:n].copy(), self.actions[:n].copy(),
                               self.rewards[:n].copy(), self.terminals[:n].copy(),
                               self.epsilons[:n].copy())


class InsertCredit:
    """Asks the replay's rate limiter before each chunk: back-pressure, never dropped data.

    The question for the next chunk goes out as soon as the last one is published (``ask``),
    so its answer is usually back before the chunk is full: the game waits on a round trip
    to the replay only when the limiter refuses.
    """

    RETRY_S = 0.01

    def __init__(self, session: zenoh.Session, keys: Keys, actor_id: str) -> None:
        self._querier = session.declare_querier(keys.credit, timeout=2.0)
        self._actor = actor_id
        self._asked = None  # the replies to the question sent ahead
        self._waited_s = 0.0
        self._since: float | None = None

    @property
    def waited_s(self) -> float:
        """Seconds spent waiting so far, the current wait included."""
        since = self._since
        return self._waited_s + (time.monotonic() - since if since is not None else 0.0)

    def ask(self, steps: int) -> None:
        """Send the question for a chunk of up to ``steps`` steps; the answer comes later."""
        self._asked = self._querier.get(payload=encode(CreditRequest(self._actor, steps)))

    def drain(self) -> None:
        """Wait for the answer to the question sent ahead. Puts and queries share one link
        and one priority, in order: once the answer is back, the replay has everything
        published before the question (closing the session earlier would drop it)."""
        replies, self._asked = self._asked, None
        for _ in replies or ():
            pass

    def wait(self, steps: int, stop: threading.Event) -> None:
        """Return once the replay grants ``steps`` steps (or ``stop`` is set)."""
        self._since = time.monotonic()
        while not stop.is_set():
            if self._asked is None:
                self.ask(steps)
            replies, self._asked = self._asked, None
            granted = None
            for reply in replies:
                if reply.ok is not None:
                    try:
                        granted = decode(reply.ok.payload, Credit).granted
                    except WireError:
                        pass
            if granted:
                break
            # Refused, or no replay to ask: hold the chunk (and the game) and ask again.
            stop.wait(self.RETRY_S if granted is False else 0.5)
        self._waited_s += time.monotonic() - self._since
        self._since = None


class ChunkStream:
    """One actor process's steps, published as chunks under its id, incarnation and seq.

    A chunk goes when it is full or when ``flush`` is called (an episode's end), once
    ``credit`` grants it (``credit=None``: no rate limiter to ask).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, actor_id: str, chunk_steps: int,
                 policy_version: Callable[[], int], credit: InsertCredit | None,
                 stop: threading.Event) -> None:
        self._pub = reliable_publisher(session, keys.transitions(actor_id))
        self._chunk = _Chunk(chunk_steps)
        self._actor, self._steps = actor_id, chunk_steps
        self._version, self._credit, self._stop = policy_version, credit, stop
        # This process's life: a restart under the same id is a new stream, never a duplicate.
        self.incarnation = time.time_ns()
        self.seq = 0
        self.sent = 0  # frames published
        if credit is not None:
            credit.ask(chunk_steps)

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
            self._credit.wait(n, self._stop)
        self._pub.put(encode(self._chunk.take(self._actor, self.incarnation, self.seq, self._version())))
        self.seq += 1
        self.sent += n
        if self._credit is not None:
            self._credit.ask(self._steps)

    def close(self) -> None:
        """Publish what is left and wait until the replay has it all."""
        self.flush()
        if self._credit is not None:
            self._credit.drain()
