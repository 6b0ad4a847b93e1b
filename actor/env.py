"""The browser's own Chrome Dino game as a Gymnasium environment."""
from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from proto.messages import FRAME_H, FRAME_W, STACK

from .browser import CLOCKS, TRANSPORTS, BrowserDied, DinoBrowser
from .preprocess import PLAY_REGION, FrameStack, preprocess

log = logging.getLogger("dino.env")

ALIVE_REWARD = 0.1
CRASH_REWARD = -1.0
ACTION_NAMES = ("noop", "jump", "duck")
GAME_FPS = 60
RELAUNCH_TRIES = 2


def _info(state: list, steps: int) -> dict:
    _, score, speed, distance, frames, trex, obstacles, _, inverted = state
    return {
        "score": int(score), "speed": float(speed), "distance": float(distance),
        "frame": int(frames), "steps": steps, "night": bool(inverted),
        "trex": {"x": trex[0], "y": trex[1], "jumping": bool(trex[2]), "ducking": bool(trex[3]),
                 "speed_drop": bool(trex[4]), "width": trex[5]},
        "obstacles": [{"type": t, "x": x, "y": y, "width": w, "height": h, "speed_offset": so}
                      for t, x, y, w, h, so in obstacles],
    }


def obstacle_hit(info: dict) -> str:
    """What the dino ran into, by the game's own type names: the obstacle overlapping it,
    else the nearest ahead ("" if none); a pterodactyl's carries its height
    (pterodactyl_50, _75 or _100)."""
    x0, x1 = info["trex"]["x"], info["trex"]["x"] + info["trex"]["width"]
    ahead = sorted((o for o in info["obstacles"] if o["x"] + o["width"] > x0), key=lambda o: o["x"])
    hit = next((o for o in ahead if o["x"] < x1), ahead[0] if ahead else None)
    if hit is None:
        return ""
    return f"{hit['type']}_{round(hit['y'])}" if hit["type"].lower() == "pterodactyl" else hit["type"]


class ChromeDinoEnv(gym.Env):
    """Chrome Dino from pixels: 4 stacked 80x80 frames; do nothing or jump (or duck).

    ``clock="stepped"`` (default): the game advances only when stepped, ``frame_skip``
    game frames per action, on a virtual clock: the same seed and actions give the same
    observations, byte for byte. ``clock="realtime"``: the game runs at its own 60 fps
    and each step applies the action and returns what is on screen now.

    Actions: 0 do nothing, 1 jump, and with ``n_actions=3`` also 2: duck on the ground,
    fast fall (speed drop) in the air.
    Reward: +0.1 per step alive, -1 on the crash. ``max_steps`` truncates an episode.
    ``info``: the game's score as shown on screen, speed, distance, the game frames of
    the episode, steps, night mode, the dino and the obstacles (type, x, y, width,
    height, speed_offset); ``browser_restarted`` when the browser died and the episode
    ended as truncated (a new browser is already running).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": GAME_FPS // 4}

    def __init__(self, frame_skip: int = 4, n_actions: int = 2, max_steps: int | None = None,
                 transport: str = "websocket", render_mode: str | None = None,
                 clock: str = "stepped") -> None:
        if n_actions not in (2, 3):
            raise ValueError("n_actions must be 2 (noop, jump) or 3 (noop, jump, duck)")
        if frame_skip < 1:
            raise ValueError("frame_skip must be >= 1")
        if transport not in TRANSPORTS:
            raise ValueError(f"unknown transport {transport!r}; choose one of {TRANSPORTS}")
        if clock not in CLOCKS:
            raise ValueError(f"unknown clock {clock!r}; choose one of {CLOCKS}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}")
        self.frame_skip = frame_skip
        self.n_actions = n_actions
        self.max_steps = max_steps
        self.transport = transport
        self.clock = clock
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": GAME_FPS / frame_skip}
        # Frames hold the play area only, or the whole canvas when it is to be rendered.
        self._region = None if render_mode == "rgb_array" else PLAY_REGION
        self.observation_space = spaces.Box(0, 255, (STACK, FRAME_H, FRAME_W), np.uint8)
        self.action_space = spaces.Discrete(n_actions)
        self._browser: DinoBrowser | None = None
        self._stack = FrameStack()
        self._steps = 0
        self._obs = np.zeros(self.observation_space.shape, np.uint8)
        self._info: dict = {"score": 0, "steps": 0}
        self._picture: np.ndarray | None = None
        self._night = False
        self.browser_restarts = 0

    @property
    def browser(self) -> DinoBrowser:
        """The browser, launched on first use."""
        if self._browser is None:
            self._browser = DinoBrowser(self.transport, self.clock, self._region)
        return self._browser

    def _observe(self, state: list) -> np.ndarray:
        browser = self.browser
        self._picture = browser.unpack_frame(state[7])
        self._night = bool(state[8])
        return preprocess(self._picture, origin=browser.region[:2])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        game_seed = int(self.np_random.integers(0, 2**31 - 1))
        try:
            state = self.browser.reset(game_seed)
        except BrowserDied as exc:
            log.warning("browser died at reset (%s); relaunching", exc)
            self._close_browser()
            state = self.browser.reset(game_seed)
        self._steps = 0
        self._obs = self._stack.reset(self._observe(state))
        self._info = _info(state, 0)
        return self._obs, dict(self._info)

    def step(self, action):
        # The plain int check first: Discrete.contains costs ~30 us, a tenth of a step.
        if not (isinstance(action, (int, np.integer)) and 0 <= action < self.n_actions) \
                and not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        try:
            state = self.browser.step(int(action), self.frame_skip)
        except BrowserDied as exc:
            # The episode cannot go on: end it as truncated, with a new browser ready.
            log.warning("browser died mid-episode (%s); ending the episode as truncated", exc)
            self._relaunch()
            self._steps += 1
            info = {**self._info, "steps": self._steps, "browser_restarted": True}
            return self._obs, 0.0, False, True, info
        self._steps += 1
        crashed = bool(state[0])
        self._obs = self._stack.push(self._observe(state))
        reward = CRASH_REWARD if crashed else ALIVE_REWARD
        truncated = not crashed and self.max_steps is not None and self._steps >= self.max_steps
        self._info = _info(state, self._steps)
        if crashed:
            self._info["crashed_into"] = obstacle_hit(self._info)
        return self._obs, reward, crashed, truncated, dict(self._info)

    def _close_browser(self) -> None:
        if self._browser is not None:
            self._browser.close()
        self._browser = None

    def _relaunch(self) -> None:
        self._close_browser()
        self.browser_restarts += 1
        for attempt in range(1, RELAUNCH_TRIES + 1):
            try:
                self.browser  # noqa: B018 - launches it
                return
            except BrowserDied as exc:
                log.warning("relaunch %d of %d failed: %s", attempt, RELAUNCH_TRIES, exc)
        # Still none: the next reset() tries once more and raises if it cannot.

    def render(self):
        """The last frame as RGB, (h, w, 3) uint8 (with ``render_mode="rgb_array"`` the
        whole 600x150 canvas, else the play area): grey 85 on white as the game's 83, and
        inverted at night as the page is; both pairs are exact in a GIF's palette."""
        if self._picture is None:
            return None
        ink, paper = (170, 0) if self._night else (85, 255)
        grey = np.where(self._picture > 127, np.uint8(ink), np.uint8(paper))
        return np.repeat(grey[..., None], 3, axis=2)

    def close(self) -> None:
        self._close_browser()
