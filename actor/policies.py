"""Policies to evaluate the environment with: baselines that read the game's state from
``info`` (scripted, random, always-jump) and a greedy Q-network from a checkpoint.

A policy is called with the newest observation and info and returns an action;
``reset()`` is called at the start of each episode.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from proto.runs import BEST_AGENT, WEIGHTS_FILE

NOOP, JUMP, DUCK = 0, 1, 2
BASELINES = ("scripted", "random", "always-jump")


class Policy:
    name = "policy"
    n_actions: int | None = None  # the action count it needs, where it fixes one

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray, info: dict) -> int:
        raise NotImplementedError


class RandomPolicy(Policy):
    """Uniform over the actions."""

    name = "random"

    def __init__(self, n_actions: int, seed: int = 0) -> None:
        self.n = n_actions
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs, info) -> int:
        return int(self.rng.integers(self.n))


class AlwaysJumpPolicy(Policy):
    """Jump whenever on the ground (the CS229 baseline)."""

    name = "always-jump"

    def __call__(self, obs, info) -> int:
        return JUMP


class ScriptedPolicy(Policy):
    """Plays from the true state in ``info``: the obstacles, the dino and the speed.

    For the nearest obstacle the dino has not yet passed, ``v`` is its speed over the
    ground in pixels per frame (the game's speed plus a pterodactyl's own offset) and
    ``gap`` the distance from the dino's back edge to the obstacle's far edge, so
    ``gap / v`` is the frames until it is behind the dino. Jump once that is below
    ``lead`` frames. High pterodactyls (y 50) fly over a standing dino and are ignored;
    low ones (y 100) are jumped; mid ones (y 75) are ducked under (or jumped, with two
    actions). With three actions the dino also speed-drops once what it jumped over is
    behind it, to land early and be ready for the next obstacle.
    """

    name = "scripted"
    HIGH_Y, MID_Y = 50, 75

    def __init__(self, n_actions: int = 3, lead: float = 26.0, duck_lead: float = 8.0) -> None:
        self.n = n_actions
        self.lead = lead
        self.duck_lead = duck_lead

    def _threat(self, info: dict):
        dx = info["trex"]["x"]
        ahead = [o for o in info.get("obstacles", ()) if o["x"] + o["width"] > dx
                 and not (o["type"] == "pterodactyl" and o["y"] <= self.HIGH_Y)]
        return min(ahead, key=lambda o: o["x"], default=None)

    def __call__(self, obs, info) -> int:
        trex = info.get("trex")
        if trex is None:
            return NOOP
        o = self._threat(info)
        if o is None:
            frames_to_pass = np.inf
        else:
            v = max(info["speed"] + o["speed_offset"], 1.0)
            frames_to_pass = (o["x"] + o["width"] - trex["x"]) / v
        if trex["jumping"]:
            # What this jump was for is behind us: come down fast.
            if self.n == 3 and frames_to_pass >= self.lead:
                return DUCK
            return NOOP
        if o is None:
            return NOOP
        if self.n == 3 and o["type"] == "pterodactyl" and o["y"] <= self.MID_Y:
            frames_to_reach = (o["x"] - trex["x"] - trex["width"]) / v
            return DUCK if frames_to_reach < self.duck_lead else NOOP
        return JUMP if frames_to_pass < self.lead else NOOP


class QNetworkPolicy(Policy):
    """Greedy in the Q-values of a network loaded from a checkpoint.

    ``path``: a file holding an encoded ``proto.messages.Weights`` payload, or a
    folder holding one as ``weights.msgpack``.
    """

    def __init__(self, path: str | Path) -> None:
        from proto.architecture import arrays, parse_architecture
        from proto.messages import Weights, decode

        from .inference import GreedyQ

        path = Path(path)
        file = path / WEIGHTS_FILE if path.is_dir() else path
        msg = decode(file.read_bytes(), Weights)
        self.greedy = GreedyQ(arrays(msg))
        self.n_actions = parse_architecture(msg.arch)[0]
        self.version = msg.version
        self.name = f"{file} (v{msg.version})"

    def __call__(self, obs, info) -> int:
        return self.greedy(obs)


def make_policy(spec: str, n_actions: int, seed: int = 0) -> Policy:
    """A policy by name (scripted, random, always-jump), or from a checkpoint's path."""
    if spec == "scripted":
        return ScriptedPolicy(n_actions)
    if spec == "random":
        return RandomPolicy(n_actions, seed)
    if spec == "always-jump":
        return AlwaysJumpPolicy()
    if spec == "best":
        return QNetworkPolicy(BEST_AGENT)
    if not Path(spec).exists():
        raise FileNotFoundError(f"no policy {spec!r}: name one of {', '.join(BASELINES)}, best, "
                                f"or give a checkpoint (a weights file or a folder with {WEIGHTS_FILE})")
    return QNetworkPolicy(spec)
