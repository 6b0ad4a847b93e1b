"""``dino bench soak``: a training `dino up`, and kill -9 of a random service every --every-s.

`dino up --actors N` (the paper's preset, the replay's shipped settings but --min-size 300)
trains; once it does, every --every-s seconds one service process is killed with SIGKILL:
an actor, the replay, the learner or the router, in a random order that kills each in turn
(a shuffle of the four, again and again; an actor or replay shard picked at random among
them). After --seconds it waits until the run is whole again (every service's process up,
env steps and updates growing) and reads the learner's last metrics row.

The figures: kills per service; ``replay_lost_chunks`` (target 0); ``replay_lost_transitions``
against the insert rate (the run's transitions over its time): at most one second of it per
replay kill (``lost_seconds_per_replay_kill`` <= 1); nothing stored twice
(``replay_duplicated_chunks`` 0: a chunk that came again was a resend, counted apart);
the resends (``replay_resent_chunks``: held already, dropped; ``replay_recovered_chunks``:
stored), what killed actors had not published (``actor_unsent_lost_steps``) and torn log
records. The final line is JSON.
"""
from __future__ import annotations

import argparse
import random
import signal
import sys
import tempfile
import time
from pathlib import Path

import psutil

from .common import emit, free_endpoint, spawn, stop
from .metrics_spans import MetricsTail

SERVICES = ("actor", "replay", "learner", "router")
RUN = "soak"
LOG_INTERVAL_S = 2.0
TARGET_LOST_S = 1.0


class _Up:
    """The `dino up` under test: its service processes and its metrics rows."""

    def __init__(self, folder: Path, actors: int, flags: list[str]) -> None:
        self.actors = actors
        self.log = open(folder / "soak.log", "w")
        self.proc = spawn("up", "--run", RUN, "--actors", str(actors), "--router", free_endpoint(),
                          "--runs-dir", str(folder), "--preset", "paper", "--min-size", "300",
                          "--log-interval-s", str(LOG_INTERVAL_S), *flags, log=self.log)
        self.rows = MetricsTail(folder / RUN / "metrics.jsonl")

    def services(self, name: str) -> list[psutil.Process]:
        """The live processes of service ``name``."""
        found = []
        for p in psutil.Process(self.proc.pid).children():
            try:
                if p.status() != psutil.STATUS_ZOMBIE and f"cli {name}" in " ".join(p.cmdline()):
                    found.append(p)
            except psutil.Error:  # ended since
                pass
        return found

    def not_whole(self) -> str:
        """What keeps the run from being whole ('' when it is)."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"dino up exited with {self.proc.returncode}")
        for name in SERVICES:
            if len(self.services(name)) < (self.actors if name == "actor" else 1):
                return f"no process of {name}"
        rows = self.rows()
        if len(rows) < 2 or rows[-1]["time"] < time.time() - 3 * LOG_INTERVAL_S:
            return "no new metrics row"
        before, last = rows[-2:]
        if last["actors_alive"] != self.actors:
            return f"actors alive: {last['actors_alive']}"
        if not (last["env_steps"] > before["env_steps"] and last["updates"] > before["updates"]):
            return "env steps or updates standing still"
        return ""

    def wait_whole(self, timeout_s: float) -> dict:
        """The newest row once the run is whole; RuntimeError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (why := self.not_whole()) and time.monotonic() < deadline:
            time.sleep(0.5)
        if why:
            raise RuntimeError(f"the run is not whole after {timeout_s:.0f} s: {why}")
        return self.rows()[-1]

    def close(self) -> None:
        stop(self.proc)
        self.log.close()


def soak(folder: Path, seconds: float, every_s: float, actors: int = 2, seed: int = 0,
         flags: list[str] = ()) -> dict:
    """Kill a service every ``every_s`` for ``seconds`` of a `dino up` in ``folder``; the
    figures of the module's docstring."""
    up = _Up(folder, actors, list(flags))
    rng = random.Random(seed)
    try:
        first = up.wait_whole(300)
        kills = {name: 0 for name in SERVICES}
        order: list[str] = []
        start = time.monotonic()
        while time.monotonic() - start + every_s <= seconds:
            time.sleep(every_s)
            order = order or rng.sample(SERVICES, len(SERVICES))
            name = order.pop()
            victims = up.services(name)
            if victims:  # none: still restarting from the kill before
                rng.choice(victims).send_signal(signal.SIGKILL)
                kills[name] += 1
        last = up.wait_whole(120)
        time.sleep(3 * LOG_INTERVAL_S)  # resends settle, and the counters of them arrive
        last = up.wait_whole(60)
        rate = (last["transitions"] - first["transitions"]) / (last["time"] - first["time"])
        lost = last["replay_lost_transitions"] - first["replay_lost_transitions"]
        return {
            "seconds": round(last["time"] - first["time"], 1), "every_s": every_s,
            "actors": actors, "kills": kills, "insert_rate": round(rate, 1),
            **{key: last[key] - first[key] for key in (
                "replay_lost_chunks", "replay_lost_transitions", "replay_duplicated_chunks",
                "replay_resent_chunks", "replay_recovered_chunks", "replay_late_chunks",
                "replay_restarts", "actor_restarts", "actor_unsent_lost_steps",
                "replay_log_torn", "env_steps", "updates")},
            "lost_seconds_per_replay_kill": round(lost / rate / max(1, kills["replay"]), 3),
            "target_lost_seconds_per_replay_kill": TARGET_LOST_S}
    finally:
        up.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench soak", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1200.0, help="how long kills go on")
    parser.add_argument("--every-s", type=float, default=60.0, help="seconds between two kills")
    parser.add_argument("--actors", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="of the order of the kills")
    parser.add_argument("--up-flag", action="append", default=[],
                        help="a flag for dino up, e.g. --up-flag=--snapshot-interval-s=60")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="dino-soak-") as folder:
        try:
            figures = soak(Path(folder), args.seconds, args.every_s, args.actors, args.seed,
                           args.up_flag)
        except RuntimeError as exc:
            print(f"bench soak: {exc}\n" + (Path(folder) / "soak.log").read_text()[-4000:],
                  file=sys.stderr)
            return 1
    emit({"bench": "soak", **figures})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
