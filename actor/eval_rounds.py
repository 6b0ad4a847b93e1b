"""Evaluation while training, at the actor: the learner asks one actor at a time to play
greedy episodes on fixed seeds with one weights version (``eval_request``), and it answers
with their scores (``evaluation``). Their steps still go to the replay as any others."""
from __future__ import annotations

import threading
import time

import numpy as np

from proto.messages import EvalRequest, Evaluation

WEIGHTS_WAIT_S = 10.0  # the longest a round waits for the version it asks for


class EvalRounds:
    """The newest request addressed to this actor that it has not played yet (requests
    arrive on a Zenoh thread; the acting thread takes them)."""

    def __init__(self) -> None:
        self._pending: EvalRequest | None = None
        self._played = 0  # the newest round taken
        self.steps = 0  # env steps played in rounds, over the process's life
        self._lock = threading.Lock()

    def offer(self, msg: EvalRequest, _where: str = "") -> None:
        with self._lock:
            if msg.round > max(self._played, self._pending.round if self._pending else 0):
                self._pending = msg

    def take(self) -> EvalRequest | None:
        with self._lock:
            msg, self._pending = self._pending, None
            if msg is not None:
                self._played = msg.round
            return msg

    def play(self, request: EvalRequest, env, policy, chunks,
             stop: threading.Event) -> Evaluation | None:
        """Play ``request``'s episodes greedily with the weights it names (or a newer
        version, if that one never arrives), frozen for the whole round; every step goes to
        ``chunks``. None if ``stop`` came first."""
        deadline = time.monotonic() + WEIGHTS_WAIT_S
        while policy.version < request.weights_version and time.monotonic() < deadline:
            if stop.wait(0.05):
                return None
            policy.refresh()
        cap, env.max_steps = env.max_steps, request.max_steps
        scores, lengths = [], []
        try:
            for episode in range(request.episodes):
                obs, info = env.reset(seed=request.seed + episode)
                chunks.add(obs[-1], 1, 0, 0.0, 0, 0.0)
                done = False
                while not done:
                    if stop.is_set():
                        return None
                    action = policy.greedy(obs)
                    obs, reward, terminated, truncated, info = env.step(action)
                    self.steps += 1
                    done = terminated or truncated
                    if not info.get("browser_restarted"):
                        chunks.add(obs[-1], 0, action, reward, int(terminated), 0.0)
                chunks.flush()
                scores.append(int(info["score"]))
                lengths.append(int(info["steps"]))
        finally:
            env.max_steps = cap
        return Evaluation(request.actor, request.round, policy.version, request.seed,
                          request.max_steps, np.array(scores), np.array(lengths))
