"""The browser's own Chrome Dino game as a Gymnasium environment."""
from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from proto.messages import FRAME_H, FRAME_W, STACK

from .browser import BrowserDied, DinoBrowser
from .preprocess import FrameStack, preprocess

log = logging.getLogger("dino.env")

ALIVE_REWARD = 0.1
CRASH_REWARD = -1.0
ACTION_NAMES = ("noop", "jump", "duck")


def _info(state: list, steps: int) -> dict:
    _, score, speed, distance, ticks, trex, obstacles, _ = state
    return {
        "score": int(score), "speed": float(speed), "distance": float(distance),
        "frame": int(ticks), "steps": steps,
        "trex": {"x": trex[0], "y": trex[1], "jumping": bool(trex[2]), "ducking": bool(trex[3])},
        "obstacles": [{"type": t, "x": x, "y": y, "width": w, "height": h, "speed_offset": so}
                      for t, x, y, w, h, so in obstacles],
    }


class ChromeDinoEnv(gym.Env):
    """Chrome Dino from pixels: 4 stacked 80x80 frames, jump or not (or duck).

    The game advances only when stepped, ``frame_skip`` game frames per action, on a
    virtual clock: the same seed and actions give the same observations.
    Reward: +0.1 per step alive, -1 on the crash. ``max_steps`` truncates an episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, frame_skip: int = 4, n_actions: int = 2, max_steps: int | None = None,
                 transport: str = "websocket", render_mode: str | None = None) -> None:
        if n_actions not in (2, 3):
            raise ValueError("n_actions must be 2 (noop, jump) or 3 (noop, jump, duck)")
        if frame_skip < 1:
            raise ValueError("frame_skip must be >= 1")
        self.frame_skip = frame_skip
        self.max_steps = max_steps
        self.transport = transport
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (STACK, FRAME_H, FRAME_W), np.uint8)
        self.action_space = spaces.Discrete(n_actions)
        self._browser: DinoBrowser | None = None
        self._stack = FrameStack()
        self._steps = 0
        self._obs = np.zeros(self.observation_space.shape, np.uint8)
        self._canvas: np.ndarray | None = None

    @property
    def browser(self) -> DinoBrowser:
        if self._browser is None:
            self._browser = DinoBrowser(self.transport)
        return self._browser

    def _observe(self, state: list) -> np.ndarray:
        self._canvas = self.browser.unpack_frame(state[7])
        return preprocess(self._canvas)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        game_seed = int(self.np_random.integers(0, 2**31 - 1))
        try:
            state = self.browser.reset(game_seed)
        except BrowserDied as exc:
            log.warning("browser died at reset (%s); relaunching", exc)
            self._relaunch()
            state = self.browser.reset(game_seed)
        self._steps = 0
        self._obs = self._stack.reset(self._observe(state))
        return self._obs, _info(state, 0)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        try:
            state = self.browser.step(int(action), self.frame_skip)
        except BrowserDied as exc:
            # The episode cannot go on; the next reset() starts a new browser.
            log.warning("browser died mid-episode (%s); ending the episode as truncated", exc)
            self._relaunch()
            return self._obs, 0.0, False, True, {"score": 0, "steps": self._steps,
                                                 "browser_restarted": True}
        self._steps += 1
        crashed = bool(state[0])
        self._obs = self._stack.push(self._observe(state))
        reward = CRASH_REWARD if crashed else ALIVE_REWARD
        truncated = not crashed and self.max_steps is not None and self._steps >= self.max_steps
        return self._obs, reward, crashed, truncated, _info(state, self._steps)

    def _relaunch(self) -> None:
        if self._browser is not None:
            self._browser.close()
        self._browser = None

    def render(self):
        if self._canvas is None:
            return None
        return np.repeat(255 - self._canvas[..., None], 3, axis=2)

    def close(self) -> None:
        if self._browser is not None:
            self._browser.close()
            self._browser = None
