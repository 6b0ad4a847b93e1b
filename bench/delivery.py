"""``dino bench delivery``: what at-least-once chunks and the replay's log cost.

An actor's ChunkStream and InsertCredit (actor/chunks.py), in this process, publish the
recorded game frames (bench/game_frames.py) step by step, chunks of 32, through a
``dino router`` to a ``dino replay`` (no rate limit, 50,000 transitions, no snapshot
during the run), as fast as they go. Two layouts, in turn within each round:

acked   the actor keeps its chunks until acknowledged (--unacked-mb's default), the replay
        logs every chunk it stores and acknowledges it once written (--log-flush-s's
        default): what `dino up` runs;
plain   the actor keeps none (--unacked-mb 0), the replay no log (--log-flush-s 0).

Per layout: the actor's CPU per step (this process: the loop, its Zenoh threads, the frames'
compression), the replay's CPU per 1,000 transitions stored, steps/s; for acked, the log's
bytes per transition and per second, and the chunks the actor held unacknowledged (at most,
and at the end). ``actor_share``: the actor's extra CPU per step over an actor's step of
``ACTOR_STEP_MS`` (docs/benchmarks.md, "`dino bench env`"): the share of its steps/s that
acknowledgements cost (target <= 2 %). Medians of --rounds. The final line is JSON.
"""
from __future__ import annotations

import argparse
import tempfile
import threading
import time

from actor.chunks import ChunkStream, InsertCredit
from actor.settings import ActorSettings
from proto.keys import Keys
from proto.messages import ReplayStats, decode
from proto.transport import open_client
from replay.service import LOG_FILE, shard_folder
from replay.settings import ReplaySettings

from . import game_frames
from .codec import ACTOR_STEP_MS
from .common import cpu_s, emit, free_endpoint, median, spawn, stop

TARGET_SHARE = 0.02


def _layout(acked: bool, steps: int, frames: dict, runs: str) -> dict:
    router = free_endpoint()
    run = f"bench-delivery-{time.time_ns()}"
    keys = Keys(run)
    flush = ReplaySettings.log_flush_s if acked else 0
    procs = [spawn("router", "--listen", router, "--auth", "off"),
             spawn("replay", "--router", router, "--run", run, "--runs-dir", runs,
                   "--capacity", "50000", "--samples-per-insert", "0",
                   "--snapshot-interval-s", "3600", "--log-flush-s", str(flush),
                   "--stats-interval-s", "0.2")]
    try:
        with open_client(router) as session:
            stats: list[ReplayStats] = []
            session.declare_subscriber(keys.replay_stats,
                                       lambda s: stats.append(decode(s.payload.to_bytes(), ReplayStats)))
            halt = threading.Event()
            credit = InsertCredit(session, keys, "bench-0")
            stream = ChunkStream(session, keys, "bench-0", 32, lambda: 1, credit, halt,
                                 ActorSettings.unacked_mb << 20 if acked else 0)
            while not stream.matching() or not stats:
                time.sleep(0.05)
            total = len(frames["first"])
            held, replay_cpu, log = 0, cpu_s(procs[1].pid), shard_folder(
                ReplaySettings(run=run, runs_dir=runs)) / LOG_FILE
            log_before = log.stat().st_size if acked else 0
            cpu, start = time.process_time(), time.perf_counter()
            for step in range(steps):
                i = step % total
                stream.add(frames["frames"][i], int(frames["first"][i]), int(frames["actions"][i]),
                           float(frames["rewards"][i]), int(frames["terminals"][i]), 0.05)
                held = max(held, len(stream.unacked))
            stream.close()
            cpu, seconds = time.process_time() - cpu, time.perf_counter() - start
            time.sleep(0.6)  # the replay has them all (close): its next stats count them
            inserted = stats[-1].inserted
            replay_cpu = cpu_s(procs[1].pid) - replay_cpu
            log_bytes = (log.stat().st_size - log_before) if acked else 0
            figures = {"actor_cpu_us_per_step": 1e6 * cpu / steps, "steps_per_s": steps / seconds,
                       "replay_cpu_ms_per_1000": 1e6 * replay_cpu / max(1, inserted),
                       "inserted": inserted, "resent": stream.resent,
                       "unacked_max": held, "unacked_end": len(stream.unacked)}
            if acked:
                figures |= {"log_bytes_per_transition": log_bytes / max(1, inserted),
                            "log_bytes_per_s": log_bytes / seconds}
            return figures
    finally:
        stop(*reversed(procs))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench delivery", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20_000, help="steps each layout publishes")
    args = parser.parse_args(argv)
    frames = game_frames.load()
    runs: dict[str, list[dict]] = {"acked": [], "plain": []}
    with tempfile.TemporaryDirectory(prefix="dino-bench-") as folder:
        for i in range(args.rounds):
            for name in (("acked", "plain") if i % 2 == 0 else ("plain", "acked")):
                runs[name].append(_layout(name == "acked", args.steps, frames, folder))
            acked, plain = runs["acked"][-1], runs["plain"][-1]
            print(f"round {i + 1}: actor {acked['actor_cpu_us_per_step']:.1f} / "
                  f"{plain['actor_cpu_us_per_step']:.1f} us per step (acked / plain), replay "
                  f"{acked['replay_cpu_ms_per_1000']:.1f} / {plain['replay_cpu_ms_per_1000']:.1f} "
                  f"ms per 1,000 transitions, log {acked['log_bytes_per_transition']:.0f} B per "
                  f"transition", flush=True)
    pick = lambda name, key: median([r[key] for r in runs[name]])  # noqa: E731
    def extra(key: str, digits: int = 2) -> float:
        """The acked layout's figure over the plain one's of the same round, median."""
        return median([x[key] - y[key] for x, y in zip(runs["acked"], runs["plain"])], digits)

    extra_us = extra("actor_cpu_us_per_step", 3)
    share = round(extra_us / (ACTOR_STEP_MS * 1000), 4)
    emit({"bench": "delivery", "steps": args.steps, "rounds": args.rounds,
          **{f"{name}_{key}": pick(name, key) for name in runs for key in
             ("actor_cpu_us_per_step", "steps_per_s", "replay_cpu_ms_per_1000")},
          "actor_extra_us_per_step": extra_us, "actor_step_ms": ACTOR_STEP_MS,
          "actor_share": share, "target_share": TARGET_SHARE,
          "replay_extra_cpu_ms_per_1000": extra("replay_cpu_ms_per_1000"),
          "log_bytes_per_transition": pick("acked", "log_bytes_per_transition"),
          "log_bytes_per_s": pick("acked", "log_bytes_per_s"),
          "unacked_max": max(r["unacked_max"] for r in runs["acked"]),
          "unacked_end": max(r["unacked_end"] for r in runs["acked"]),
          "resent": sum(r["resent"] for r in runs["acked"])})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
