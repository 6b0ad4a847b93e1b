"""A stand-in for actors on real Zenoh: publishes chunks, statuses and episodes as they do."""
import threading
import time

import numpy as np

from proto.keys import Keys
from proto.messages import ActorStatus, Episode, TransitionChunk, encode
from proto.transport import open_client, reliable_publisher


class SyntheticActor:
    """Random 80x80 frames in episodes of 20 steps, published like an actor's chunks."""

    def __init__(self, router: str, run: str, actor: str = "syn-0", steps_per_s: float = 400,
                 chunk: int = 16) -> None:
        self.keys, self.actor, self.chunk = Keys(run), actor, chunk
        self.period = chunk / steps_per_s
        self.session = open_client(router)
        self.env_steps = 0
        self.seq = 0
        self.incarnation = time.time_ns()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.weights_versions: list[int] = []

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.session.close()

    def _run(self) -> None:
        rng = np.random.default_rng(0)
        chunks = reliable_publisher(self.session, self.keys.transitions(self.actor))
        status = reliable_publisher(self.session, self.keys.actor_status(self.actor))
        token = self.session.liveliness().declare_token(self.keys.alive("actor", self.actor))
        episodes = reliable_publisher(self.session, self.keys.episodes(self.actor))
        n = self.chunk
        while not self._stop.wait(self.period):
            first = np.zeros(n, np.uint8)
            terminals = np.zeros(n, np.uint8)
            pos = (self.env_steps + np.arange(n)) % 20
            first[pos == 0] = 1
            terminals[pos == 19] = 1
            chunks.put(encode(TransitionChunk(
                self.actor, self.incarnation, self.seq, 1, rng.integers(0, 256, (n, 80, 80), dtype=np.uint8), first,
                rng.integers(0, 2, n).astype(np.uint8), np.full(n, 0.1, np.float32), terminals,
                np.full(n, 0.1, np.float32))))
            self.seq += 1
            self.env_steps += n
            for _ in range(int(terminals.sum())):
                episodes.put(encode(Episode(self.actor, 7, 20, False)))
            status.put(encode(ActorStatus(self.actor, self.incarnation, self.env_steps, self.env_steps // 20, 1, 0.1)))
        token.undeclare()
