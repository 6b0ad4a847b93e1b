"""What the benchmarks share: local services as processes, a filler, medians, the JSON line."""
from __future__ import annotations

import json
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import time

import numpy as np

from proto.keys import Keys
from proto.messages import CreditRequest, TransitionChunk, encode
from proto.transport import open_client, reliable_publisher
from replay.table import Table


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _settings_variables() -> set[str]:
    """DINO_<FIELD> of every field of every service, and DINO_PRESET."""
    import dataclasses

    from cli.services import SERVICES
    return {"DINO_PRESET", *(f"DINO_{f.name.upper()}" for s in SERVICES.values()
                             for f in dataclasses.fields(s.settings))}


def spawn(*args: str, quiet: bool = True, cpus: set[int] | None = None,
          log=None, module: str = "cli") -> subprocess.Popen:
    """``dino ARGS`` as a process of its own; the caller's DINO_* settings do not reach it,
    so a benchmark measures what its flags say (where the browser is, and the like, do).
    ``cpus``: the only CPUs it and what it starts (a browser) may run on; ``log``: a file
    open for writing that takes its output; ``module``: another module to run than dino's."""
    out = log if log is not None else subprocess.DEVNULL if quiet else None
    settings = _settings_variables()
    env = {k: v for k, v in os.environ.items() if k not in settings}
    pin = None if cpus is None else (lambda: os.sched_setaffinity(0, cpus))
    return subprocess.Popen([sys.executable, "-m", module, *args], stdout=out, stderr=out,
                            start_new_session=True, env=env, preexec_fn=pin)


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def random_chunks(actor: str, n_chunks: int, steps: int = 32, episode: int = 50, seed: int = 0):
    """Chunks of random frames in episodes of ``episode`` steps, as an actor sends them."""
    rng = np.random.default_rng(seed)
    for seq in range(n_chunks):
        pos = (seq * steps + np.arange(steps)) % episode
        yield TransitionChunk(
            actor, seed, seq, 1, rng.integers(0, 256, (steps, 80, 80), dtype=np.uint8),
            (pos == 0).astype(np.uint8), rng.integers(0, 2, steps).astype(np.uint8),
            np.full(steps, 0.1, np.float32), (pos == episode - 1).astype(np.uint8),
            np.full(steps, 0.1, np.float32))


def random_table(capacity: int, n_chunks: int) -> Table:
    """A Table of ``capacity`` holding ``n_chunks`` of random_chunks: what the in-process
    loops the benchmarks measure beside the services sample from."""
    table = Table(capacity)
    for c in random_chunks("plain", n_chunks):
        table.add(c.actor, c.frames, c.first, c.actions, c.rewards, c.terminals, c.epsilons)
    return table


def fill_replay(router: str, run: str, transitions: int, actor: str = "bench-0") -> None:
    with open_client(router) as session:
        pub = reliable_publisher(session, Keys(run).transitions(actor))
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)  # the first puts before a subscriber matches are lost
        for chunk in random_chunks(actor, transitions // 32 + 1):
            pub.put(encode(chunk))
        # A round trip to the replay after the last put: once it is answered, the replay
        # has them all (closing the session earlier drops what its queue still holds).
        list(session.get(Keys(run).credit, payload=encode(CreditRequest(actor, 1)), timeout=10))


def wait_for(predicate, timeout_s: float, every_s: float = 0.5):
    """The first true value of ``predicate()`` within ``timeout_s``, else its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    return predicate()


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all its threads) process ``pid`` has used so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def median(values: list[float], digits: int = 2) -> float:
    return round(statistics.median(values), digits)


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"


def emit(figures: dict) -> None:
    """The final JSON line of a benchmark."""
    print(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), **figures}))
