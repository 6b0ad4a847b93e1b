"""The recorded game frames (``game_frames``) as an actor's env, for fleets larger than a
machine's browsers: the Gymnasium API of ``actor.env.ChromeDinoEnv``, observations that
follow the recording whatever the actions (they only reach the chunks), at a browser's pace.
"""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK

from . import game_frames

BROWSER_RATE = 450.0
"""Steps per second of one actor with its headless browser here (docs/benchmarks.md, "How
many actors one replay and one learner take")."""


class RecordedGame(gym.Env):
    """Each episode is one of the recording's, chosen by the env's seed, from its reset
    frame to its crash (terminated) or to its last frame (truncated). ``rate`` steps per
    second at most (0: as fast as it goes); ``max_steps`` truncates, as the game's does."""

    metadata = {"render_modes": []}

    def __init__(self, rate: float = BROWSER_RATE, n_actions: int = 3,
                 max_steps: int | None = None, arrays: dict | None = None) -> None:
        self.arrays = arrays if arrays is not None else game_frames.load()
        self.recorded = game_frames.episodes(self.arrays["first"])
        self.action_space = gym.spaces.Discrete(n_actions)
        self.observation_space = gym.spaces.Box(0, 255, (STACK, FRAME_H, FRAME_W), np.uint8)
        self.max_steps = max_steps
        self._period = 1.0 / rate if rate > 0 else 0.0
        self._due = time.perf_counter()
        self._episode = self.recorded[0]
        self._row = self._steps = 0
        self._stack = np.zeros((STACK, FRAME_H, FRAME_W), np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._episode = self.recorded[int(self.np_random.integers(len(self.recorded)))]
        self._row, self._steps = self._episode.start, 0
        self._stack[:] = self.arrays["frames"][self._row]
        return self._stack.copy(), self._info()

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        if self._period:
            now = time.perf_counter()
            if self._due > now:
                time.sleep(self._due - now)
            self._due = max(self._due, now) + self._period
        self._row += 1
        self._steps += 1
        self._stack[:-1] = self._stack[1:]
        self._stack[-1] = self.arrays["frames"][self._row]
        terminated = bool(self.arrays["terminals"][self._row])
        truncated = not terminated and (self._row == self._episode.stop - 1 or (
            self.max_steps is not None and self._steps >= self.max_steps))
        return (self._stack.copy(), float(self.arrays["rewards"][self._row]), terminated,
                truncated, self._info())

    def _info(self) -> dict:
        # The recording keeps no score: its steps stand in for it.
        return {"score": self._steps, "steps": self._steps,
                "speed": float(self.arrays["speed"][self._row]), "crashed_into": ""}

    def close(self) -> None:
        pass
