"""``dino eval``: play N seeded episodes with a policy and report the game's scores.

    dino eval --policy scripted|random|always-jump|best|CHECKPOINT --episodes N --seed S
              [--max-steps 10000] [--n-actions 2|3] [--workers W] [--record run.gif|run.mp4]
              [--out eval.json]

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

import argparse
import dataclasses
import json
import logging
import math
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from actor.browser import CLOCKS, TRANSPORTS, BrowserDied, BrowserMissing
from actor.env import GAME_FPS, ChromeDinoEnv
from actor.policies import BASELINES, Policy, make_policy
from proto.runs import WEIGHTS_FILE

GIF_MAX_FRAMES = 900  # a GIF keeps the last this many frames, 60 s at K=4 (an MP4: all)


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

    def __init__(self, path: str | Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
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


def add_flags(p: argparse.ArgumentParser) -> None:
    p.description = __doc__.split("\n\n")[0]
    p.add_argument("--policy", default="scripted",
                   help=f"{', '.join(BASELINES)}, best (the shipped agent), or a checkpoint: a "
                        f"Weights file or a folder holding {WEIGHTS_FILE} (default: scripted)")
    p.add_argument("--episodes", type=int, default=10, help="episodes to play (default: 10)")
    p.add_argument("--seed", type=int, default=0,
                   help="episode i is played from seed S + i (default: 0)")
    p.add_argument("--max-steps", type=int, default=10_000,
                   help="truncate an episode after this many steps; 0: no cap (default: 10000)")
    p.add_argument("--frame-skip", type=int, default=4, help="game frames per action (default: 4)")
    p.add_argument("--n-actions", type=int, choices=(2, 3), default=None,
                   help="2 (noop, jump) or 3 (+ duck); default: the checkpoint's, else 2")
    p.add_argument("--workers", type=int, default=1,
                   help="browsers playing the episodes at once, a process each; about one per "
                        "core (default: 1)")
    p.add_argument("--transport", choices=TRANSPORTS, default="websocket")
    p.add_argument("--clock", choices=CLOCKS, default="stepped")
    p.add_argument("--record", metavar="PATH", default=None,
                   help="write one episode as a .gif or .mp4")
    p.add_argument("--record-episode", type=int, default=0,
                   help="which episode to record, counted from 0 (default: 0)")
    p.add_argument("--out", metavar="PATH", default=None,
                   help="also write the final JSON (with every episode) to this file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    if args.episodes < 1:
        parser.error("--episodes must be 1 or more")
    if args.max_steps < 0 or args.frame_skip < 1:
        parser.error("--max-steps must be >= 0 and --frame-skip >= 1")
    if args.record and not 0 <= args.record_episode < args.episodes:
        parser.error("--record-episode must name one of the episodes played")
    if args.workers < 1 or (args.record and args.workers > 1):
        parser.error("--workers must be 1 or more, and 1 with --record")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        n_actions = args.n_actions or 2
        policy = make_policy(args.policy, n_actions, args.seed)
        if policy.n_actions is not None:
            if args.n_actions is not None and args.n_actions != policy.n_actions:
                parser.error(f"--n-actions {args.n_actions}: the checkpoint's network has "
                             f"{policy.n_actions} actions")
            n_actions = policy.n_actions
        recorder = Recorder(args.record, GAME_FPS / args.frame_skip) if args.record else None
    except (FileNotFoundError, ValueError) as exc:
        print(f"dino eval: error: {exc}", file=sys.stderr)
        return 2
    settings = dict(frame_skip=args.frame_skip, n_actions=n_actions,
                    max_steps=args.max_steps or None, transport=args.transport, clock=args.clock)
    env = None
    try:
        if args.workers == 1:
            env = ChromeDinoEnv(**settings, render_mode="rgb_array" if args.record else None)
            env.browser  # noqa: B018 - launch it now, so that episode times are play alone
        print(f"policy {policy.name}, {args.episodes} episode(s) from seed {args.seed} "
              f"(episode i from seed {args.seed} + i), K={args.frame_skip}, {n_actions} actions, "
              f"cap {args.max_steps or 'none'} steps, {args.clock} clock over {args.transport}, "
              f"{args.workers} browser(s)", flush=True)
        progress = ProgressBar(args.episodes, enabled=False if args.no_progress else None)
        finished = []

        def report(r: EpisodeResult) -> None:
            finished.append(r)
            progress.clear()
            print(f"episode {r.episode}: score {r.score}, {r.steps} steps"
                  f"{' (truncated)' if r.truncated else ''}, {r.seconds:.1f} s", flush=True)
            if args.workers > 1:
                progress.show(len(finished), 0, 0, force=True)

        started = time.monotonic()
        if env is not None:
            results = run_episodes(env, policy, range(args.episodes), args.seed, recorder,
                                   args.record_episode, progress, report)
        else:
            results = run_in_parallel(args.workers, settings, args.policy, n_actions,
                                      args.episodes, args.seed, report)
        wall_s = time.monotonic() - started
        progress.close()
    except BrowserMissing as exc:
        print(f"dino eval: error: {exc}", file=sys.stderr)
        return 1
    except BrowserDied as exc:
        print(f"dino eval: error: the browser failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ndino eval: interrupted", file=sys.stderr)
        return 130
    finally:
        if env is not None:
            env.close()
        if recorder is not None:
            recorder.close()
    s = {**summarize(results), "workers": args.workers, "wall_s": round(wall_s, 1)}
    print(f"score mean {s['score_mean']} std {s['score_std']} max {s['score_max']} | "
          f"length mean {s['length_mean']} std {s['length_std']} max {s['length_max']} steps | "
          f"{s['truncated']} of {s['episodes']} truncated | {s['steps_per_s']} steps/s a browser, "
          f"{s['wall_s']:.0f} s with {args.workers}")
    if recorder is not None:
        print(f"recorded episode {args.record_episode} ({recorder.kept} frames) to {args.record}")
    summary = {"policy": args.policy, "weights_version": getattr(policy, "version", None),
               "seed": args.seed, "n_actions": n_actions, "frame_skip": args.frame_skip,
               "max_steps": args.max_steps, **s, "scores": [r.score for r in results],
               "lengths": [r.steps for r in results],
               "results": [dataclasses.asdict(r) for r in results]}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "results"}))
    return 0
