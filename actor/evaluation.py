"""Evaluation: seeded, greedy episodes played with a policy, and the game's scores
(``dino eval``).

Episode i is played from seed S + i, so that any episode can be played again alone
(``--seed S+i --episodes 1``) and W browsers can share the episodes. Prints one line per
episode, then mean, std and max of the score and of the episode
length (agent steps), and a final JSON line with the same figures; ``--out`` also writes
them to a file, with each episode's score, length, speed and obstacle at its end. A
progress bar goes to stderr while it runs. ``--record`` writes one episode
(``--record-episode``) as a GIF or an MP4 of the whole canvas, at the game's own pace
(60 / K frames per second).
"""
from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np

from proto.bounds import AT_LEAST_ONE, NON_NEGATIVE

from .browser import BrowserDied, BrowserMissing, Clock
from .env import GAME_FPS, ChromeDinoEnv
from .policies import Policy, make_policy

GIF_MAX_FRAMES = 900  # a GIF keeps the last this many frames, 60 s at K=4 (an MP4: all)
GAME_FIELDS = ("frame_skip", "n_actions", "max_steps", "transport")
"""The actor's settings (ActorSettings) an evaluation plays the game with."""
GAME_DEFAULTS = {"max_steps": 10_000, "n_actions": None}
"""Where an evaluation's default is not the actor's: each episode is capped, and a
checkpoint plays its own network's actions (a baseline BASELINE_ACTIONS)."""
BASELINE_ACTIONS = 2


@dataclass
class EvalSettings:
    """What an evaluation plays, besides the game's settings (GAME_FIELDS)."""

    policy: str = "scripted"
    """scripted, random, always-jump, best (the shipped agent), or a checkpoint: a Weights file or a folder holding weights.msgpack."""
    episodes: Annotated[int, AT_LEAST_ONE] = 10
    """Episodes to play."""
    seed: int = 0
    """Episode i is played from seed S + i."""
    workers: Annotated[int, AT_LEAST_ONE] = 1
    """Browsers playing the episodes at once, a process each; about one per core (1 with --record)."""
    clock: Clock = "stepped"
    """stepped: the game advances only when stepped, as the actors play it; realtime: at its own 60 fps."""
    record: str = ""
    """Write one episode to this file, a .gif or an .mp4 (empty: none)."""
    record_episode: Annotated[int, NON_NEGATIVE] = 0
    """Which episode to record, counted from 0."""
    out: str = ""
    """Also write the final JSON (with every episode) to this file (empty: none)."""
    no_progress: bool = False
    """No progress bar on stderr (there is one only where stderr is a terminal)."""


@dataclass
class EpisodeResult:
    episode: int
    score: int
    steps: int
    frames: int
    truncated: bool
    seconds: float
    speed: float  # the game's speed at the end
    obstacle: str  # what the dino ran into ("" when truncated)


class Recorder:
    """Collects rendered frames of one episode and writes them as a GIF or an MP4."""

    def __init__(self, path: str | Path, frame_skip: int) -> None:
        self.path = Path(path)
        self.fps = GAME_FPS / frame_skip
        suffix = self.path.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise ValueError(f"--record {path}: the file must end in .gif or .mp4")
        self.gif = suffix == ".gif"
        self._frames: deque = deque(maxlen=GIF_MAX_FRAMES)
        self._writer = None
        self.count = 0

    @property
    def kept(self) -> int:
        return len(self._frames) if self.gif else self.count

    def add(self, rgb: np.ndarray) -> None:
        import cv2

        self.count += 1
        if self.gif:  # kept as grey (the frames are), made colour when written
            self._frames.append(np.ascontiguousarray(rgb[..., 0]))
            return
        bgr = np.ascontiguousarray(rgb[..., ::-1])
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = bgr.shape[:2]
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"),
                                           self.fps, (w, h))
            if not self._writer.isOpened():
                raise RuntimeError(f"cannot write an MP4 to {self.path}")
        self._writer.write(bgr)

    def close(self) -> None:
        import cv2

        if self._writer is not None:
            self._writer.release()
        elif self.gif and self._frames:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            animation = cv2.Animation()
            animation.frames = [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in self._frames]
            animation.durations = [max(1, round(1000 / self.fps))] * len(self._frames)
            animation.loop_count = 0
            # Quality 8 is OpenCV's palette that holds the rendered greys exactly.
            if not cv2.imwriteanimation(str(self.path), animation, [cv2.IMWRITE_GIF_QUALITY, 8]):
                raise RuntimeError(f"cannot write a GIF to {self.path}")


class ProgressBar:
    """A one-line progress bar on stderr (only where stderr is a terminal)."""

    def __init__(self, total: int, enabled: bool | None = None) -> None:
        self.total = total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._last = 0.0

    def show(self, done: int, steps: int, score: int, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < 0.2):
            return
        self._last = now
        width = 30
        filled = int(width * done / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        what = (f"{self.total} episode(s) done" if done >= self.total else
                f"episode {done + 1}/{self.total}: step {steps}, score {score}")
        sys.stderr.write(f"\r\033[K[{bar}] {what}")
        sys.stderr.flush()

    def clear(self) -> None:
        """Erase the bar, so that a line printed next starts clean."""
        if self.enabled:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def run_episodes(env: ChromeDinoEnv, policy: Policy, episodes, seed: int,
                 recorder: Recorder | None = None, record_episode: int = 0,
                 progress: ProgressBar | None = None, on_episode=None) -> list[EpisodeResult]:
    """Play the episodes numbered ``episodes`` (an iterable), episode i from seed + i."""
    results = []
    for done, ep in enumerate(episodes):
        start = time.perf_counter()
        obs, info = env.reset(seed=seed + ep)
        policy.reset()
        recording = recorder is not None and ep == record_episode
        if recording:
            recorder.add(env.render())
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            steps += 1
            if recording:
                recorder.add(env.render())
            if progress is not None:
                progress.show(done, steps, info["score"])
        result = EpisodeResult(ep, int(info["score"]), steps, int(info.get("frame", 0)),
                               bool(truncated), round(time.perf_counter() - start, 3),
                               round(float(info.get("speed", 0.0)), 3),
                               info.get("crashed_into", ""))
        results.append(result)
        if on_episode is not None:
            on_episode(result)
        if progress is not None:
            progress.show(done + 1, 0, 0, force=True)
    return results


def _worker(settings: dict, policy_spec: str, n_actions: int, seed: int, todo, done) -> None:
    """One of --workers processes: its own browser and policy, episodes from a queue."""
    def episodes():
        while (ep := todo.get()) is not None:
            yield ep

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # and close the browser on the way
    policy = make_policy(policy_spec, n_actions, seed)
    env = ChromeDinoEnv(**settings)
    try:
        env.browser  # noqa: B018 - launched before the first episode's clock starts
        run_episodes(env, policy, episodes(), seed, on_episode=done.put)
    except (BrowserMissing, BrowserDied) as exc:
        done.put(exc)
    finally:
        env.close()


def run_in_parallel(workers: int, settings: dict, policy_spec: str, n_actions: int,
                    episodes: int, seed: int, on_episode) -> list[EpisodeResult]:
    """The episodes shared out among ``workers`` processes, one browser each."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    todo, done = ctx.Queue(), ctx.Queue()
    for ep in range(episodes):
        todo.put(ep)
    for _ in range(workers):
        todo.put(None)
    procs = [ctx.Process(target=_worker, args=(settings, policy_spec, n_actions, seed, todo, done),
                         daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    results = []
    try:
        while len(results) < episodes:
            got = done.get()
            if isinstance(got, Exception):
                raise got
            results.append(got)
            on_episode(got)
    finally:
        for p in procs:
            if len(results) < episodes:  # stopped early: the others need not finish
                p.terminate()
            p.join(timeout=30)
    return sorted(results, key=lambda r: r.episode)


def summarize(results: list[EpisodeResult]) -> dict:
    scores = np.array([r.score for r in results], float)
    lengths = np.array([r.steps for r in results], float)
    seconds = sum(r.seconds for r in results)
    return {
        "episodes": len(results),
        "score_mean": round(float(scores.mean()), 1), "score_std": round(float(scores.std()), 1),
        "score_max": int(scores.max()), "score_min": int(scores.min()),
        "length_mean": round(float(lengths.mean()), 1), "length_std": round(float(lengths.std()), 1),
        "length_max": int(lengths.max()),
        "truncated": sum(r.truncated for r in results),
        "steps_per_s": round(float(lengths.sum()) / seconds, 1) if seconds else math.nan,
    }


def load_policy(spec: str, n_actions: int | None, seed: int) -> tuple[Policy, int]:
    """The policy ``spec`` names and the actions it plays: a checkpoint's own, which
    ``n_actions`` must match where given; a baseline's ``n_actions`` (None:
    BASELINE_ACTIONS). FileNotFoundError or ValueError name the fix."""
    policy = make_policy(spec, n_actions or BASELINE_ACTIONS, seed)
    if policy.n_actions is None:
        return policy, n_actions or BASELINE_ACTIONS
    if n_actions not in (None, policy.n_actions):
        raise ValueError(f"--n-actions {n_actions}: the checkpoint's network has "
                         f"{policy.n_actions} actions")
    return policy, policy.n_actions


def evaluate(settings: EvalSettings, game: dict, policy: Policy,
             recorder: Recorder | None) -> dict:
    """Play the episodes with ``policy`` in the game of ``game`` (GAME_FIELDS, with the
    policy's actions), a line printed for each, then the summary, which is returned."""
    env_settings = dict(frame_skip=game["frame_skip"], n_actions=game["n_actions"],
                        max_steps=game["max_steps"] or None, transport=game["transport"],
                        clock=settings.clock)
    env = None
    try:
        if settings.workers == 1:
            env = ChromeDinoEnv(**env_settings, render_mode="rgb_array" if recorder else None)
            env.browser  # noqa: B018 - launch it now, so that episode times are play alone
        print(f"policy {policy.name}, {settings.episodes} episode(s) from seed {settings.seed} "
              f"(episode i from seed {settings.seed} + i), K={game['frame_skip']}, "
              f"{game['n_actions']} actions, cap {game['max_steps'] or 'none'} steps, "
              f"{settings.clock} clock over {game['transport']}, {settings.workers} browser(s)",
              flush=True)
        progress = ProgressBar(settings.episodes, enabled=False if settings.no_progress else None)
        finished = []

        def report(r: EpisodeResult) -> None:
            finished.append(r)
            progress.clear()
            print(f"episode {r.episode}: score {r.score}, {r.steps} steps"
                  f"{' (truncated)' if r.truncated else ''}, {r.seconds:.1f} s", flush=True)
            if settings.workers > 1:
                progress.show(len(finished), 0, 0, force=True)

        started = time.monotonic()
        if env is not None:
            results = run_episodes(env, policy, range(settings.episodes), settings.seed, recorder,
                                   settings.record_episode, progress, report)
        else:
            results = run_in_parallel(settings.workers, env_settings, settings.policy,
                                      game["n_actions"], settings.episodes, settings.seed, report)
        wall_s = time.monotonic() - started
        progress.close()
    finally:
        if env is not None:
            env.close()
        if recorder is not None:
            recorder.close()
    s = {**summarize(results), "workers": settings.workers, "wall_s": round(wall_s, 1)}
    print(f"score mean {s['score_mean']} std {s['score_std']} max {s['score_max']} | "
          f"length mean {s['length_mean']} std {s['length_std']} max {s['length_max']} steps | "
          f"{s['truncated']} of {s['episodes']} truncated | {s['steps_per_s']} steps/s a browser, "
          f"{s['wall_s']:.0f} s with {settings.workers}")
    if recorder is not None:
        print(f"recorded episode {settings.record_episode} ({recorder.kept} frames) to "
              f"{settings.record}")
    summary = {"policy": settings.policy, "weights_version": getattr(policy, "version", None),
               "seed": settings.seed, "n_actions": game["n_actions"],
               "frame_skip": game["frame_skip"], "max_steps": game["max_steps"], **s,
               "scores": [r.score for r in results], "lengths": [r.steps for r in results],
               "results": [dataclasses.asdict(r) for r in results]}
    if settings.out:
        Path(settings.out).parent.mkdir(parents=True, exist_ok=True)
        Path(settings.out).write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "results"}))
    return summary
