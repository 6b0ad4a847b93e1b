"""Real game frames: a fixture recorded once from the browser game, which benchmarks and
tests replay as an actor's chunks, in play order with the episodes' boundaries.

``dino bench codec --record`` plays the episodes of ``EPISODES`` (actor/env.py's
ChromeDinoEnv, three actions, the stepped clock: the same seeds replay the same game) and
keeps what an actor puts in its chunks, step by step: the newest frame of each
observation with its ``first`` (reset) flag, action, reward and terminal; and, to tell
what the set covers, the game's speed and night mode at each frame.
"""
from __future__ import annotations

import io
import lzma
from pathlib import Path

import numpy as np

from proto.messages import TransitionChunk

FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "game-frames.npz.xz"
TOP_SPEED = 13.0  # the game's maximum, reached about 1,750 steps into an episode
EPISODES = (("scripted", 2200), ("random", 300), ("scripted", 500), ("random", 300),
            ("random", 300))
"""(policy, step cap) of each episode recorded: a long one past the top speed (and through
night mode), short ones of the early game that end in crashes."""
ARRAYS = {"frames": np.uint8, "first": np.uint8, "actions": np.uint8, "rewards": np.float32,
          "terminals": np.uint8, "speed": np.float32, "night": np.uint8}


def record(path: Path = FIXTURE, seed: int = 0) -> dict[str, np.ndarray]:
    """Play ``EPISODES`` from ``seed`` and write them to ``path``."""
    from actor.env import ChromeDinoEnv
    from actor.policies import RandomPolicy, ScriptedPolicy

    rows: dict[str, list] = {name: [] for name in ARRAYS}

    def keep(obs, first, action, reward, terminal, info) -> None:
        for name, value in zip(ARRAYS, (obs[-1], first, action, reward, terminal,
                                        info["speed"], info["night"])):
            rows[name].append(value)

    env = ChromeDinoEnv(n_actions=3)
    try:
        for i, (name, cap) in enumerate(EPISODES):
            policy = ScriptedPolicy(3) if name == "scripted" else RandomPolicy(3, seed + i)
            policy.reset()
            obs, info = env.reset(seed=seed + i)
            keep(obs, 1, 0, 0.0, 0, info)
            for _ in range(cap):
                action = policy(obs, info)
                obs, reward, terminated, _, info = env.step(action)
                keep(obs, 0, action, reward, int(terminated), info)
                if terminated:
                    break
    finally:
        env.close()
    arrays = {name: np.array(values, dtype) for (name, dtype), values in zip(ARRAYS.items(), rows.values())}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(lzma.compress(buffer.getvalue(), preset=9 | lzma.PRESET_EXTREME))
    return arrays


def load(path: Path = FIXTURE) -> dict[str, np.ndarray]:
    """The recorded arrays, one row per frame in play order (``ARRAYS``)."""
    if not path.is_file():
        raise FileNotFoundError(f"no recorded frames at {path}: record them with "
                                f"'dino bench codec --record'")
    with np.load(io.BytesIO(lzma.decompress(path.read_bytes()))) as f:
        return {name: f[name] for name in ARRAYS}


def episodes(first: np.ndarray) -> list[slice]:
    """Each episode's rows: from one reset frame to the next."""
    starts = np.flatnonzero(first).tolist() + [len(first)]
    return [slice(a, b) for a, b in zip(starts, starts[1:])]


def chunks(arrays: dict[str, np.ndarray], steps: int) -> list[TransitionChunk]:
    """The recording as the chunks an actor of ``steps`` steps per chunk sends: full ones,
    and each episode's last one flushed early at its end (epsilon 0.05 throughout)."""
    slices = [slice(i, min(i + steps, e.stop)) for e in episodes(arrays["first"])
              for i in range(e.start, e.stop, steps)]
    cols = ("frames", "first", "actions", "rewards", "terminals")
    return [TransitionChunk("bench-0", 1, seq, 1, *(np.ascontiguousarray(arrays[c][s]) for c in cols),
                            np.full(s.stop - s.start, 0.05, np.float32))
            for seq, s in enumerate(slices)]


def summary(arrays: dict[str, np.ndarray]) -> dict:
    """What the recording covers, per episode."""
    out = []
    for e in episodes(arrays["first"]):
        speed = arrays["speed"][e]
        out.append({"frames": e.stop - e.start, "crashed": bool(arrays["terminals"][e].any()),
                    "max_speed": round(float(speed.max()), 2),
                    "frames_at_top_speed": int((speed >= TOP_SPEED).sum()),
                    "night_frames": int(arrays["night"][e].sum())})
    return {"frames": len(arrays["first"]), "episodes": out}
