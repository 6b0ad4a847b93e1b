"""``dino up``: the whole system on this machine, each service its own OS process, supervised.

Its flags are its own (below) plus every field of every service's settings, from the table
of services: one flag per field, named as in the service, except where two services have
a field of the same name with different defaults (then ``--<service>-<field>``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from proto.access import (USERS, CredentialsError, actor_user, ensure_secrets, ensure_tls,
                          secrets_dir)
from proto.bounds import AT_LEAST_ONE, NON_NEGATIVE
from proto.runs import ResumeMode
from proto.transport import DEFAULT_ROUTER, endpoint_host

from .presets import PRESETS
from .services import SERVICES
from .flags import Option, add_options, options, to_flags

log = logging.getLogger("up")

STOP_GRACE_S = 8.0  # SIGTERM first; whatever still runs after this gets SIGKILL
REPLAY_STOP_GRACE_S = 60.0  # a replay writes its snapshot on SIGTERM: 3.2 GB at 500,000 transitions
BACKOFF_S = (1.0, 2.0, 5.0, 10.0, 30.0)  # waits before restart 1, 2, ... of a service
START_S = 20.0  # a service that fails by itself this soon after its first start is not restarted
STABLE_S = 60.0  # a service that ran this long starts its back-off again from the first wait
RUN_FILE = "run.json"
ROOT = Path(__file__).resolve().parent.parent


@dataclass
class UpSettings:
    actors: Annotated[int, AT_LEAST_ONE] = 1
    """Actor processes (each runs one headless Chromium, about one core)."""
    replay_shards: Annotated[int, AT_LEAST_ONE] = 1
    """Replay processes, each a shard of the replay with its own storage (--capacity each), rate limiter and snapshot; each actor's chunks go to one, fixed by its id."""
    run: str = ""
    """Run id shared by every service, logs and checkpoints (default: <algo>-<date>-<time>)."""
    router: str = DEFAULT_ROUTER
    """Endpoint the router listens on and every service connects to."""
    runs_dir: str = "runs"
    """Folder of runs/<run>/ (metrics, episodes, checkpoints, replay snapshots, run.json)."""
    resume: ResumeMode = "no"
    """Continue the run named by --run from its checkpoint and replay snapshot (counters, weights, metrics): no, yes, or auto (where they are there)."""
    seed: int = 0
    """Seed of the run: the learner's and the replay's, and actor i's game and exploration seed 1000 * seed + i."""
    duration_s: Annotated[float, NON_NEGATIVE] = 0.0
    """Stop by itself after this many seconds (0: run until Ctrl-C, SIGTERM or the learner's --total-env-steps)."""
    auth: Literal["on", "off"] = "on"
    """on: the router lets in only this run's services, by the credentials dino up keeps in runs/<run>/secrets/, each limited to its own keys; off: anyone who reaches --router."""


# Fields dino up sets for every service itself, from its own flags.
OWN = ("router", "run", "runs_dir", "resume", "seed", "id", "listen", "auth", "users",
       "credentials", "shard", "shards", "replay_shards")
MANAGED = ("replay", "learner", "actor")  # the router's settings are all dino up's own


def service_options(defaults: dict) -> dict[str, list[Option]]:
    """The flags dino up offers for each service's fields, keyed by service."""
    by_name: dict[str, list[tuple[str, Option]]] = {}
    for name in MANAGED:
        for o in options(SERVICES[name].settings, defaults):
            if o.name not in OWN:
                by_name.setdefault(o.name, []).append((name, o))
    out: dict[str, list[Option]] = {name: [] for name in MANAGED}
    for field, owners in by_name.items():
        shared = len({(o.kind, o.default) for _, o in owners}) == 1
        for service, o in owners:
            flag = o.flag if shared else f"--{service}-{o.flag[2:]}"
            out[service].append(dataclasses.replace(o, flag=flag))
    return out


def add_up_options(parser: argparse.ArgumentParser, defaults: dict) -> None:
    add_options(parser, options(UpSettings, defaults))
    # One flag per field, however many services take it; where their docs differ, its help
    # gives each service's (the messages --shm-mb sends are each service's own).
    by_flag: dict[str, list[tuple[str, Option]]] = {}
    for service, opts in service_options(defaults).items():
        for o in opts:
            by_flag.setdefault(o.flag, []).append((service, o))
    merged = []
    for owners in by_flag.values():
        first = owners[0][1]
        if len({o.doc for _, o in owners}) > 1:
            first = dataclasses.replace(first, doc=" ".join(f"{service}: {o.doc}"
                                                            for service, o in owners))
        merged.append(first)
    add_options(parser, merged)


def up_settings(args: argparse.Namespace, parser: argparse.ArgumentParser):
    """dino up's own settings and, per service, the settings it runs that service with."""
    up = UpSettings(**{f.name: getattr(args, f.name) for f in dataclasses.fields(UpSettings)})
    if up.resume == "yes" and not up.run:
        parser.error("--resume needs --run RUN_ID, the run to continue")
    chosen = {service: {o.name: getattr(args, o.dest) for o in opts}
              for service, opts in service_options(PRESETS[args.preset]).items()}
    run = up.run or f"{chosen['learner']['algo']}-{time.strftime('%Y%m%d-%H%M%S')}"
    up = dataclasses.replace(up, run=run)
    secrets = secrets_dir(up.runs_dir, run)

    def credentials(user: str) -> str:
        return str(secrets / user) if up.auth == "on" else ""

    shards = up.replay_shards
    services = {
        "router": SERVICES["router"].settings(listen=up.router, run=run, auth=up.auth,
                                              users=str(secrets / USERS)),
        **{replay_name(i, shards): SERVICES["replay"].settings(
            **chosen["replay"], router=up.router, run=run, runs_dir=up.runs_dir,
            resume=up.resume, seed=up.seed + i, shard=i, shards=shards,
            credentials=credentials("replay")) for i in range(shards)},
        "learner": SERVICES["learner"].settings(**chosen["learner"], router=up.router, run=run,
                                                runs_dir=up.runs_dir, resume=up.resume,
                                                seed=up.seed, replay_shards=shards,
                                                credentials=credentials("learner")),
    }
    for i in range(up.actors):
        services[f"actor-{i}"] = SERVICES["actor"].settings(
            **chosen["actor"], router=up.router, run=run, id=f"actor-{i}", seed=1000 * up.seed + i,
            replay_shards=shards, credentials=credentials(actor_user(f"actor-{i}")))
    return up, services


def replay_name(shard: int, shards: int) -> str:
    """The service name of a replay shard: ``replay`` alone, ``replay-<shard>`` among several."""
    return "replay" if shards == 1 else f"replay-{shard}"


def _record_run(up: UpSettings, services: dict, argv: list[str], preset: str) -> None:
    """Append this session's command, code version, machine and settings to run.json."""
    path = Path(up.runs_dir) / up.run / RUN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    record = json.loads(path.read_text()) if path.is_file() and up.resume != "no" else {"sessions": []}
    git = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty", "--abbrev=40"],
                         capture_output=True, text=True)
    record["sessions"].append({
        "command": " ".join(["dino", *argv]),
        "preset": preset,
        "git_commit": git.stdout.strip() or "unknown",
        "machine": {"hostname": platform.node(), "cpu": _cpu_model(), "cores": os.cpu_count(),
                    "python": platform.python_version()},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        # A sharded replay's are shard 0's (the others differ in shard and seed).
        "settings": {name.removesuffix("-0") if name == "replay-0" else name: dataclasses.asdict(s)
                     for name, s in services.items()
                     if name in ("replay", "replay-0", "learner", "actor-0")},
    })
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, path)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


class Child:
    """One supervised service process."""

    def __init__(self, name: str, command: str, settings) -> None:
        self.name, self.command, self.settings = name, command, settings
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.started = 0.0
        self.restart_at: float | None = None

    def start(self) -> None:
        if self.proc is not None:  # what a dead service left behind (a killed actor's browser)
            _signal_group(self.proc, signal.SIGKILL)
        # Its own process group, so that a stop reaches chromedriver and Chromium too.
        self.proc = subprocess.Popen([sys.executable, "-m", "cli", self.command,
                                      *to_flags(self.settings)], start_new_session=True)
        self.started = time.monotonic()

    def exited(self) -> int | None:
        """The exit status, once, when the process has just ended."""
        if self.proc is None or self.restart_at is not None or self.proc.poll() is None:
            return None
        return self.proc.returncode

    def failed_to_start(self, status: int, now: float) -> bool:
        """Its own error soon after its first start (a bad flag, no browser): restarting cannot
        fix it. One killed by a signal (status < 0) is restarted, however soon."""
        return status > 0 and self.restarts == 0 and now - self.started < START_S

    def schedule_restart(self, now: float) -> float:
        if now - self.started >= STABLE_S:
            self.restarts = 0
        wait = BACKOFF_S[min(self.restarts, len(BACKOFF_S) - 1)]
        self.restarts += 1
        self.restart_at = now + wait
        if hasattr(self.settings, "resume"):  # go on from its own files, never overwrite them
            self.settings = dataclasses.replace(self.settings, resume="auto")
        return wait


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


def stop_all(children: list[Child]) -> None:
    """SIGTERM every service (actors first, router last), then SIGKILL what is left after
    its grace (a replay's is longer: it writes its snapshot).

    Only the service's own process gets SIGTERM, so an actor closes its browser itself;
    the group SIGKILL afterwards takes whatever a service left behind.
    """
    procs = [(c.name, c.proc) for c in children if c.proc is not None]
    for _, proc in reversed(procs):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    signalled = time.monotonic()
    for name, proc in reversed(procs):
        grace = REPLAY_STOP_GRACE_S if name.startswith("replay") else STOP_GRACE_S
        try:
            proc.wait(timeout=max(0.1, signalled + grace - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in %.0f s; killing it", name, grace)
    for _, proc in procs:
        if proc.poll() is None or _group_alive(proc):
            _signal_group(proc, signal.SIGKILL)
        proc.wait()


def run_up(up: UpSettings, services: dict, stop: threading.Event, argv: list[str],
           preset: str) -> int:
    from actor.browser import BrowserMissing, check_installed

    try:
        check_installed()
    except BrowserMissing as exc:
        print(f"dino up: error: {exc}", file=sys.stderr)
        return 1
    _record_run(up, services, argv, preset)
    if up.auth == "on":  # kept from session to session: a resumed run's remote actors stay in
        folder = secrets_dir(up.runs_dir, up.run)
        try:
            ensure_secrets(folder, [s.id for name, s in services.items() if name.startswith("actor-")])
            proto, host, _ = endpoint_host(up.router)
            if proto == "tls":
                ensure_tls(folder, ["localhost", host])
        except (CredentialsError, OSError) as exc:
            print(f"dino up: error: cannot make the run's credentials in {folder}: {exc}",
                  file=sys.stderr)
            return 1
    children = [Child(name, name.split("-")[0], s) for name, s in services.items()]
    for child in children:
        child.start()
    log.info("run %s: router on %s, replay%s, learner (%s), %d actor(s); Ctrl-C stops all",
             up.run, up.router, f" in {up.replay_shards} shards" if up.replay_shards > 1 else "",
             services["learner"].algo, up.actors)
    deadline = time.monotonic() + up.duration_s if up.duration_s > 0 else None
    rc = 0
    try:
        while not stop.wait(0.2):
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            done = False
            for child in children:
                status = child.exited()
                if status == 0 and child.name == "learner":
                    log.info("the learner reached its --total-env-steps; stopping the run")
                    done = True
                elif status is not None and child.failed_to_start(status, now):
                    log.error("%s failed to start (status %d); stopping the run", child.name, status)
                    done, rc = True, 1
                elif status is not None:
                    wait = child.schedule_restart(now)
                    log.error("%s exited with status %d; restart %d in %.0f s", child.name,
                              status, child.restarts, wait)
                elif child.restart_at is not None and now >= child.restart_at:
                    child.restart_at = None
                    child.start()
                    log.info("%s restarted (restart %d)", child.name, child.restarts)
            if done:
                break
    finally:
        log.info("stopping every service")
        stop_all(children)
    return rc
