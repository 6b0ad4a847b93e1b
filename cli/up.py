"""``dino up``: the whole system on this machine, each service its own OS process."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from proto.transport import DEFAULT_ROUTER

log = logging.getLogger("up")

STOP_GRACE_S = 8.0  # SIGTERM first; whatever still runs after this gets SIGKILL


@dataclass
class UpSettings:
    actors: int = 1
    """Actor processes (each runs one headless Chromium, about one core)."""
    algo: str = "dqn"
    """Update rule of the learner: dqn, ddqn or esarsa."""
    run: str = ""
    """Run id shared by every service, logs and checkpoints (default: <algo>-<date>-<time>)."""
    router: str = DEFAULT_ROUTER
    """Endpoint the router listens on and every service connects to."""
    runs_dir: str = "runs"
    """Folder of runs/<run>/metrics.jsonl."""
    log_interval_s: float = 10.0
    """Seconds between two lines of the learner log."""
    capacity: int = 50_000
    """Transitions kept by the replay."""
    min_size: int = 1_000
    """Transitions stored before training starts (the paper's OBSERVATION)."""
    samples_per_insert: float = 1.0
    """Transitions sampled per transition inserted, held by back-pressure (0: off; the paper: 16)."""
    max_steps: int = 0
    """Truncate actor episodes after this many steps (0: no cap)."""
    resume: str = "no"
    """Continue the run named by --run from its checkpoint and replay snapshot (counters, weights, metrics): no, yes, or auto (where they are there)."""
    duration_s: float = 0.0
    """Stop by itself after this many seconds (0: run until Ctrl-C or SIGTERM)."""


def _spawn(args: list[str]) -> subprocess.Popen:
    # Its own process group, so that a stop reaches chromedriver and Chromium too.
    return subprocess.Popen([sys.executable, "-m", "cli", *args], start_new_session=True)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _group_alive(proc: subprocess.Popen) -> bool:
    try:
        os.killpg(proc.pid, 0)
        return True
    except ProcessLookupError:
        return False


def stop_all(procs: list[tuple[str, subprocess.Popen]]) -> None:
    """SIGTERM every service (actors first, router last), then SIGKILL what is left.

    Only the service's own process gets SIGTERM, so an actor closes its browser itself;
    the group SIGKILL afterwards takes whatever a service left behind.
    """
    for _, proc in reversed(procs):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for name, proc in reversed(procs):
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in %.0f s; killing it", name, STOP_GRACE_S)
    for _, proc in procs:
        if proc.poll() is None or _group_alive(proc):
            _signal_group(proc, signal.SIGKILL)
        proc.wait()


def run_up(s: UpSettings, stop: threading.Event) -> int:
    from actor.browser import BrowserMissing, check_installed

    try:
        check_installed()
    except BrowserMissing as exc:
        print(f"dino up: error: {exc}", file=sys.stderr)
        return 1
    run = s.run or f"{s.algo}-{time.strftime('%Y%m%d-%H%M%S')}"
    common = ["--router", s.router, "--run", run]
    procs = [("router", _spawn(["router", "--listen", s.router]))]
    procs.append(("replay", _spawn(["replay", *common, "--capacity", str(s.capacity),
                                    "--min-size", str(s.min_size), "--runs-dir", s.runs_dir,
                                    "--samples-per-insert", str(s.samples_per_insert),
                                    "--resume", s.resume])))
    procs.append(("learner", _spawn(["learner", *common, "--algo", s.algo, "--runs-dir", s.runs_dir,
                                     "--log-interval-s", str(s.log_interval_s),
                                     "--resume", s.resume])))
    for i in range(s.actors):
        procs.append((f"actor-{i}", _spawn(["actor", *common, "--id", f"actor-{i}",
                                            "--max-steps", str(s.max_steps)])))
    log.info("run %s: router on %s, replay, learner (%s), %d actor(s); Ctrl-C stops all",
             run, s.router, s.algo, s.actors)
    deadline = time.monotonic() + s.duration_s if s.duration_s > 0 else None
    rc = 0
    reported: set[str] = set()
    try:
        while not stop.wait(0.5):
            if deadline is not None and time.monotonic() >= deadline:
                break
            for name, proc in procs:
                if proc.poll() is not None and name not in reported:
                    reported.add(name)
                    log.error("%s exited with status %d", name, proc.returncode)
            core_down = any(name in reported for name in ("router", "replay", "learner"))
            actors_down = all(name in reported for name, _ in procs if name.startswith("actor-"))
            if core_down or actors_down:
                rc = 1
                break
    finally:
        log.info("stopping every service")
        stop_all(procs)
    return rc
