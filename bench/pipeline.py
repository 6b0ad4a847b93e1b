"""``dino bench pipeline``: env steps/s of N actors and the learner's updates/s in the whole
distributed system, against the same work done in one place, measured in the same run.

solo       N processes at once, each the actor's loop with nothing published: ChromeDinoEnv
           (actor.env, with the actor service's defaults) stepped by its EpsilonGreedy
           chooser (actor.service; epsilon 0.1 as an actor starts) over the learner's default
           network (dueling) with its initial weights; steps/s summed over the N.
baseline   the same N loops beside a plain in-process learner loop (random batches from a
           full local replay table of TABLE_CAPACITY, the learner's default network, batch
           and threads) training flat out: the same work as the distributed system, in one
           place. Each loop of solo and baseline runs in a session of its own, as each
           service does.
processes  `dino router`, `dino replay` (rate limiting off: --samples-per-insert 0; the
           baseline table's capacity), `dino learner` (training) and N `dino actor`
           processes on this machine; env steps/s from the learner's metrics.jsonl over
           spans of --seconds, after a warm-up that lasts until the learner trains and the
           replay's ring has been written through once, as the baseline's table was before
           it was measured ("distributed" in the JSON line). The first write to each page of
           a ring costs a page fault: while a 50,000 ring filled, inserting a chunk took 2.0
           ms of the replay's CPU instead of 0.55 (docs/benchmarks.md, "Pipeline").
no_training  the same, but the replay never serves a batch, so the learner takes no
           gradient step: what publishing, routing and inserting cost the actors alone.
pinned     baseline and processes, each side held to the same CPUs in both layouts: the
           learner on the first CPU, the actors (their browsers too) on the others. Of the
           two services only the distributed system has, the replay runs on the learner's
           CPU and the router on any: most of the replay's work, drawing and gathering
           batches, is what the baseline's learner does on its own CPU; beside the actors
           it took their env steps for the learner's sampling (docs/benchmarks.md,
           "Pipeline"). Both layouts are up at once and run in turn (interleaved()), the
           other paused whole with SIGSTOP: a baseline window, then --cycles times a
           distributed window and a baseline window, each distributed window compared with
           the mean of the two around it. These VMs' speed drifts within a minute by a
           third or more; between two runs of a minute or two each, the drift counted as
           distribution (pairs of runs, until 2026-12-20: docs/benchmarks.md). The windows
           are short (SETTLE_S and the window lengths beside it), so a paused stack misses
           no reply or lease, and the ring is written through once, before the first; a
           distributed window's env steps come from the actors' statuses (status_rate()).
           The baseline's actor loops act as the stack's actors do (Loops' follow): before
           each baseline window they take the newest weights the stack's actors took and
           the epsilon they act with. With the initial weights and EPSILON they ended
           episodes after about 103 steps where the stack's, trained, went 235-257 steps,
           into a faster game whose frames cost the browser about 12 % more each
           (docs/benchmarks.md, "The baseline's actors play the stack's policy").
           Unpinned (--unpinned), the kernel splits the cores between learning and acting
           differently in the two layouts (autogroup shares them by session, and the
           layouts have different sessions), and each ratio alone measures that split as
           much as distribution.
shipped    the replay's defaults (the rate limiter at 2 samples per insert; the default
           capacity, still filling while measured), as `dino up` runs: env steps/s, updates/s
           and the samples per insert achieved.
compose    the same stack through docker compose (--scale actor=N), with --compose; the
           images must build (docker/local-context.sh --wheel where no PyTorch index is
           reachable) and an engine must answer (DOCKER_HOST; else podman's API is started).

Each figure is the median of --rounds spans (of the windows, for the pinned layouts). The
target is ``keeps_of_baseline``: the median over the pinned distributed windows of each
one's figure over its two baseline windows' (sandwiched()), env steps/s and updates/s both
>= 0.9 (each window's in ``keeps_of_baseline_per_cycle``).
The final line is JSON.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from proto.access import SHARED_ACTOR, USERS, actor_user, ensure_secrets, secrets_dir
from proto.keys import Keys
from proto.messages import ActorStatus
from proto.transport import Rejections, defended, open_client
from replay.storage import FrameRing

from .common import emit, free_endpoint, median, spawn, stop

ROOT = Path(__file__).resolve().parent.parent
EPSILON = 0.1  # the learner's epsilon_start: what actors use at the start of a run
NEVER = 10**9  # a replay min size no run reaches: no batch is ever served
# The replay capacity of both layouts' learners: the baseline's table and the distributed
# replay (small enough to fill in the warm-up).
TABLE_CAPACITY = 6000
# The learner's log interval: each window costs it a metrics row, TensorBoard scalars and a
# heap trim, so no shorter than the spans (10 s by default) need; dino up logs every 10 s.
LOG_INTERVAL_S = "5"
# interleaved(): the layouts run in turn, in windows of about the same length, short enough
# for the paused stack to miss nothing: paused for a baseline window (SETTLE_S +
# BASELINE_WINDOW_S), under the 5 s that the learner's requests for batches wait for a reply
# and the 10 s of Zenoh's lease. Each window's figures start SETTLE_S after it resumes; the
# learner logs a row, the counters of its windows, every ROW_INTERVAL_S (a row and its heap
# trim took 0.5 ms, 1.1 at most, on 2026-12-21).
SETTLE_S = 0.5
BASELINE_WINDOW_S = 3.5
STACK_WINDOW_S = 4.0
KEEP_UP_S = 8.0  # through the stack's warm-up, the longest the loops stay paused
ROW_INTERVAL_S = "1"


# --- solo: the actor's loop, publishing nothing ---------------------------------------------

def role_cpus(pinned: bool) -> dict[str, set[int] | None]:
    """The CPUs of each side: with ``pinned`` (and 2 CPUs or more) the learner's the first,
    the replay's the learner's (the module's docstring, "pinned", says why), the actors'
    the others; else any. The router has none: it runs anywhere."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pinned or len(cpus) < 2:
        return {"learner": None, "replay": None, "actor": None}
    return {"learner": {cpus[0]}, "replay": {cpus[0]}, "actor": set(cpus[1:])}


def _place(cpus: set[int] | None) -> None:
    """Start a session of its own, as `dino up` and spawn() start each service: with the
    kernel's autogroup scheduling (Debian's default) the cores are shared fairly between
    sessions, then between the threads within one. The baseline's loops must be shared out
    as the distributed services are, or the comparison measures the scheduler. With
    ``cpus``, run only on those (before the browser starts: it inherits them)."""
    os.setsid()
    if cpus is not None:
        os.sched_setaffinity(0, cpus)


# The slots of a loop's counters in shared memory; VERSION: the weights version an actor
# loop acts with (0: the initial weights).
STEPS, EPISODES, UPDATES, VERSION = range(4)


def _actor_loop(seed: int, cpus, followed, counts, ready, done) -> None:
    """``followed``: None, or a Followed's (path, version, epsilon): whenever the version
    moves, act with the weights in the file and that epsilon, as an actor takes new ones."""
    _place(cpus)  # with its browser, as an actor service's browser is in its session
    import numpy as np
    import torch

    from actor.env import ChromeDinoEnv
    from actor.service import EpsilonGreedy
    from actor.settings import ActorSettings
    from learner.settings import LearnerSettings
    from proto.messages import Weights, decode

    torch.set_num_threads(1)
    actor = ActorSettings()  # the game as the actor service plays it (3 actions, not 2)
    env = ChromeDinoEnv(frame_skip=actor.frame_skip, n_actions=actor.n_actions,
                        max_steps=actor.max_steps or None, transport=actor.transport)
    # The network the distributed actors act with: the learner's (dueling by default).
    policy = EpsilonGreedy(int(env.action_space.n), EPSILON, np.random.default_rng(seed),
                           dueling=LearnerSettings().dueling)
    seen = 0
    try:
        obs, _ = env.reset(seed=seed)
        ready.release()
        while not done.is_set():
            if followed is not None and followed[1].value != seen:
                seen = followed[1].value
                policy.offer(decode(Path(followed[0]).read_bytes(), Weights))
                policy.refresh()
                policy.epsilon = followed[2].value
                counts[VERSION] = policy.version
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            counts[STEPS] += 1
            if terminated or truncated:
                obs, _ = env.reset()
                counts[EPISODES] += 1
    finally:
        env.close()


def baseline_table():
    """The baseline learner's Table: TABLE_CAPACITY, every slot of its ring written once (what
    the distributed replay's ``fill`` waits for)."""
    from .common import random_table

    return random_table(TABLE_CAPACITY, -(-FrameRing.slots_for(TABLE_CAPACITY) // 32))


def _learner_loop(cpus, counts, ready, done) -> None:
    """The plain learner loop (bench learner's), training flat out beside the solo actors."""
    _place(cpus)
    import numpy as np

    from learner.settings import LearnerSettings
    from learner.trainer import Trainer, configure_torch

    settings = LearnerSettings(device="cpu")
    table = baseline_table()
    configure_torch(settings)
    trainer, rng = Trainer(settings), np.random.default_rng(0)
    ready.release()
    while not done.is_set():
        trainer.step(table.sample(settings.batch_size, rng, settings.n_step))
        counts[UPDATES] += 1


def _signal_sessions(pids: list[int], sig: int) -> None:
    """``sig`` to the session each of ``pids`` leads, what it started (a browser) with it."""
    for pid in pids:
        os.killpg(pid, sig)


class Followed:
    """A policy for actor loops to follow, in shared memory and a file: the newest weights
    (a Weights payload), the epsilon to act with, and a version that moves with each."""

    def __init__(self, ctx) -> None:
        self._folder = tempfile.TemporaryDirectory(prefix="dino-bench-weights-")
        self.path = str(Path(self._folder.name) / "weights.msgpack")
        self.version, self.epsilon = ctx.RawValue("q", 0), ctx.RawValue("d", EPSILON)

    def shared(self) -> tuple:
        """What an actor loop is given."""
        return self.path, self.version, self.epsilon

    def set(self, payload: bytes, epsilon: float) -> None:
        """Only while the loops are paused: they read the file when the version moves. A loop
        may have been paused inside a read of the last one, which then goes on reading the
        file it opened: the new one goes in beside it, and replaces it whole."""
        Path(self.path + ".new").write_bytes(payload)
        os.replace(self.path + ".new", self.path)
        self.epsilon.value = epsilon
        self.version.value += 1

    def close(self) -> None:
        self._folder.cleanup()


class Loops:
    """``n`` actor loops and, with ``learner``, the plain learner loop, each a process in a
    session of its own that counts its work in shared memory, the parent reading the counters
    over spans. pause() stops every session whole (the browsers too), resume() continues it.
    With ``follow``, the actor loops act with the policy given to follow() (else with the
    network's initial weights and EPSILON)."""

    def __init__(self, n: int, learner: bool = False, pinned: bool = False,
                 follow: bool = False) -> None:
        ctx = mp.get_context("spawn")
        cpus = role_cpus(pinned)
        ready, self._done = ctx.Semaphore(0), ctx.Event()
        self._followed = Followed(ctx) if follow else None
        shared = self._followed.shared() if follow else None
        loops = [(_actor_loop, (1 + i, cpus["actor"], shared)) for i in range(n)]
        if learner:
            loops.append((_learner_loop, (cpus["learner"],)))
        self._counts, self._n = [ctx.RawArray("q", 4) for _ in loops], n
        self._procs = [ctx.Process(target=target, args=(*args, counts, ready, self._done),
                                   daemon=True)
                       for (target, args), counts in zip(loops, self._counts)]
        for p in self._procs:
            p.start()
        try:
            deadline, started = time.monotonic() + 300, 0
            while started < len(self._procs):  # each in its session (pause() signals it)
                if ready.acquire(timeout=1):
                    started += 1
                elif not all(p.is_alive() for p in self._procs):
                    raise RuntimeError("a baseline loop exited as it started")
                elif time.monotonic() > deadline:
                    raise RuntimeError("a baseline loop did not start in 300 s")
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "Loops":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def counts(self) -> list[int]:
        """Env steps, episodes ended and updates, summed over the loops."""
        return [sum(c[slot] for c in self._counts) for slot in (STEPS, EPISODES, UPDATES)]

    def versions(self) -> list[int]:
        """The weights version each actor loop acts with (0: the initial weights)."""
        return [c[VERSION] for c in self._counts[:self._n]]

    def follow(self, payload: bytes, epsilon: float) -> None:
        """The actor loops act with these weights (a Weights payload) and epsilon from
        their next step; only while they are paused."""
        self._followed.set(payload, epsilon)

    def span(self, seconds: float) -> tuple[float, float, float]:
        """Env steps/s, updates/s and env steps per episode (per_episode()) over the next
        ``seconds``."""
        before, start = self.counts(), time.perf_counter()
        time.sleep(seconds)
        after, elapsed = self.counts(), time.perf_counter() - start
        steps, episodes, updates = (a - b for a, b in zip(after, before))
        return steps / elapsed, updates / elapsed, per_episode(steps, episodes)

    def pause(self) -> None:
        _signal_sessions([p.pid for p in self._procs], signal.SIGSTOP)

    def resume(self) -> None:
        _signal_sessions([p.pid for p in self._procs], signal.SIGCONT)

    def close(self) -> None:
        self._done.set()
        for p in self._procs:
            try:
                os.killpg(p.pid, signal.SIGCONT)  # a stopped loop cannot see that it is done
            except ProcessLookupError:
                pass  # exited, or failed before its session began
        for p in self._procs:
            p.join(timeout=30)
            if p.is_alive():
                p.kill()
        if self._followed is not None:
            self._followed.close()


def solo(n: int, rounds: int, seconds: float, learner: bool = False,
         pinned: bool = False) -> tuple[list[float], list[float], list[float]]:
    """Summed env steps/s of ``n`` actor loops running at once, one value per span of
    ``seconds``; with ``learner``, beside a plain learner loop training flat out, its
    updates/s; and the env steps per episode ended in each span (per_episode())."""
    with Loops(n, learner, pinned) as loops:
        spans = [loops.span(seconds) for _ in range(rounds)]
    steps, updates, lengths = zip(*spans)
    return list(steps), list(updates), list(lengths)


def per_episode(steps: int, episodes: int) -> float:
    """Env steps per episode ended: a reset is a round trip to the page of its own, so the
    layouts step alike only where their policies end episodes about as often. The steps of
    a span over the episodes it ended (its steps when none ended)."""
    return round(steps / max(episodes, 1), 1)


def sandwiched(baselines: list[float], distributed: list[float]) -> list[float]:
    """Each distributed window's figure over the mean of the baseline windows just before
    and just after it, for windows in the order baseline, distributed, baseline, ...
    baseline (one baseline more than distributed): a drift of the machine's speed that is
    steady over the three cancels."""
    if len(baselines) != len(distributed) + 1:
        raise ValueError(f"{len(distributed)} distributed windows need {len(distributed) + 1} "
                         f"baselines around them, not {len(baselines)}")
    return [round(d / ((before + after) / 2), 3)
            for d, before, after in zip(distributed, baselines, baselines[1:]) if before + after]


def _as_measured(run: tuple[list[float], list[float], list[float]]) -> tuple[list[float], ...]:
    """A solo() run in measure()'s shape: no samples per insert or batch waits."""
    steps, updates, lengths = run
    return steps, updates, [], [], lengths


# --- the distributed system: metrics.jsonl rows -> env steps/s over spans -------------------

def _rows(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip().startswith("{")]


class MetricsTail:
    """The rows of a growing metrics.jsonl, each line parsed once: the benchmark reads
    twice a second, and parsing the whole file each time would cost the CPU it measures."""

    def __init__(self, path: Path) -> None:
        self._path, self._offset, self._rows = path, 0, []

    def __call__(self) -> list[dict]:
        if self._path.exists():
            with self._path.open("rb") as f:
                f.seek(self._offset)
                text = f.read()
            whole = text[:text.rfind(b"\n") + 1]  # a line still being written waits
            self._offset += len(whole)
            self._rows += _rows(whole.decode())
        return self._rows


def warmed_up(rows, n: int, warmup_timeout_s: float, alive=lambda: True,
              training: bool = True, fill: int = 0, wait=lambda: time.sleep(0.5)) -> dict:
    """The first row at which ``n`` actors are alive, steps grow, the replay has inserted
    ``fill`` transitions and (``training``) the learner trains, or the last row with the
    actors stepping once ``warmup_timeout_s`` has passed; ``wait()`` between two looks."""
    deadline = time.monotonic() + warmup_timeout_s
    while True:
        if not alive():
            raise RuntimeError("a service of the stack exited during warm-up")
        up = [r for r in rows() if r.get("actors_alive") == n and r.get("env_steps", 0) > 0]
        ready = up and (not training or up[-1].get("updates", 0) > 0) \
            and up[-1].get("transitions", 0) >= fill
        if up and (ready or time.monotonic() > deadline):
            return up[-1]
        if time.monotonic() > deadline + 120:
            raise RuntimeError(f"{n} actor(s) never stepped; last rows: {rows()[-2:]}")
        wait()


def between(start: dict, end: dict) -> tuple[float, ...]:
    """Env steps/s, the learner's updates/s, samples per insert, the share of the time the
    learner waited for batches and env steps per episode (per_episode()) from metrics row
    ``start`` to row ``end``; rows carry the learner's own clock."""
    span = end["time"] - start["time"]
    steps = end["env_steps"] - start["env_steps"]
    inserted = end.get("transitions", 0) - start.get("transitions", 0)
    sampled = end.get("replay_sampled", 0) - start.get("replay_sampled", 0)
    return (steps / span, (end.get("updates", 0) - start.get("updates", 0)) / span,
            sampled / inserted if inserted > 0 else 0.0,
            (end.get("batch_wait_s", 0) - start.get("batch_wait_s", 0)) / span,
            per_episode(steps, end.get("episodes", 0) - start.get("episodes", 0)))


def measure(rows, n: int, rounds: int, seconds: float, warmup_timeout_s: float,
            alive=lambda: True, training: bool = True,
            fill: int = 0) -> tuple[list[float], ...]:
    """The figures of between() over ``rounds`` consecutive spans of ``seconds``, from the
    metrics rows ``rows()`` returns, the first starting once warmed_up(); one list each."""
    start = warmed_up(rows, n, warmup_timeout_s, alive, training, fill)
    spans = []
    while len(spans) < rounds:
        time.sleep(0.5)
        if not alive():
            raise RuntimeError("a service of the stack exited")
        later = [r for r in rows() if r["time"] >= start["time"] + seconds]
        if later:
            spans.append(between(start, later[0]))
            start = later[0]
    return tuple(list(figure) for figure in zip(*spans))


def within(rows: list[dict], since: float, until: float) -> tuple[float, ...]:
    """between() the first and the last of ``rows`` logged from ``since`` to ``until``."""
    inside = [r for r in rows if since <= r["time"] <= until]
    if len(inside) < 2:
        raise RuntimeError(f"the learner logged {len(inside)} row(s) from {since:.1f} to "
                           f"{until:.1f}: it is stuck, or its rows are further apart")
    return between(inside[0], inside[-1])


def status_rate(statuses: list[tuple[float, str, int]], n: int, since: float,
                until: float) -> float:
    """Env steps/s of ``n`` actors from ``since`` to ``until``, each actor's from the first
    to the last of its ``statuses`` (time received, actor, env steps) in that time, summed.
    A metrics row holds the env steps of each actor's latest status; in a window that starts
    as the stack resumes, the learner's rows and the actors' statuses start together, the
    rows a little later each time (each waits for a gradient step to end), so rows would
    count a second of statuses per row interval: 2-5 % too few env steps."""
    per_actor: dict[str, list[tuple[float, int]]] = {}
    for received, actor, steps in statuses:
        if since <= received <= until:
            per_actor.setdefault(actor, []).append((received, steps))
    heard = [s for s in per_actor.values() if len(s) >= 2]
    if len(heard) < n:
        raise RuntimeError(f"{len(heard)} of {n} actors sent two statuses from {since:.1f} "
                           f"to {until:.1f}")
    return sum((s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0]) for s in heard)


class Stack:
    """`dino router`, `dino replay` (rate limiting off: --samples-per-insert 0; the baseline
    table's capacity), `dino learner` and ``n`` `dino actor` processes, each a session of
    its own.
    ``training=False``: the replay never holds enough to serve a batch (its min size is out
    of reach), so the learner takes no gradient step: the pipeline's cost alone.
    ``shipped``: the replay's default rate limiter and capacity, as `dino up` runs it (else
    the learner free-running, and warm_up() waits for the ring to be written through).
    ``pinned``: the learner, the replay and the actors on the CPUs of role_cpus.
    ``log_interval_s``: the learner's, which its metrics rows (the counters read) follow."""

    def __init__(self, n: int, training: bool = True, shipped: bool = False,
                 pinned: bool = False, log_interval_s: str = LOG_INTERVAL_S) -> None:
        cpus = role_cpus(pinned)
        router, run = free_endpoint(), f"bench-pipeline-{n}"
        self.n, self.training = n, training
        self._runs = tempfile.TemporaryDirectory(prefix="dino-bench-")
        runs = self._runs.name
        common = ["--router", router, "--run", run]
        idle = [] if training else ["--min-size", str(NEVER)]
        # Frames are written to every slot once: transitions are fewer than frames.
        self.fill = 0 if shipped else FrameRing.slots_for(TABLE_CAPACITY)
        replay_flags = [] if shipped else ["--samples-per-insert", "0",
                                           "--capacity", str(TABLE_CAPACITY)]
        # Authenticated, with the router's access control, as dino up runs them.
        secrets = secrets_dir(runs, run)
        ensure_secrets(secrets, [f"bench-{i}" for i in range(n)])
        self._procs = [
            spawn("router", "--listen", router, "--run", run, "--users", str(secrets / USERS)),
            spawn("replay", *common, "--runs-dir", runs, *replay_flags,
                  "--snapshot-interval-s", "0", *idle, "--credentials", str(secrets / "replay"),
                  cpus=cpus["replay"]),
            spawn("learner", *common, "--runs-dir", runs, "--log-interval-s", log_interval_s,
                  "--credentials", str(secrets / "learner"), cpus=cpus["learner"])]
        self._procs += [spawn("actor", *common, "--id", f"bench-{i}",
                              "--credentials", str(secrets / actor_user(f"bench-{i}")),
                              cpus=cpus["actor"]) for i in range(n)]
        self.rows = MetricsTail(Path(runs) / run / "metrics.jsonl")
        self.statuses: list[tuple[float, str, int]] = []  # with listen()
        self.epsilon, self.weights = EPSILON, None  # with listen()
        self._router, self._run, self._secrets, self._sessions = router, run, secrets, []

    def __enter__(self) -> "Stack":
        return self

    def __exit__(self, *exc) -> None:
        self.resume()  # a stopped service cannot stop
        for session in self._sessions:
            session.close()
        stop(*reversed(self._procs))
        self._runs.cleanup()

    def alive(self) -> bool:
        return all(p.poll() is None for p in self._procs)

    def listen(self) -> None:
        """From now on, each actor's status as it arrives (the time, the actor, its env
        steps) in ``statuses``, and the epsilon the actors act with in ``epsilon``: heard as
        the learner hears them, with the learner's user. And the newest weights the actors
        take, as a Weights payload, in ``weights``: heard as an actor hears them, with the
        actors' shared user."""
        def heard(msg: ActorStatus, _where: str) -> None:
            self.statuses.append((time.time(), msg.actor, msg.env_steps))
            self.epsilon = msg.epsilon

        def took(payload) -> None:
            # A copy: a payload held in the learner's shared memory would keep a part of its
            # pool (8 MB, a weights message 5.0 MB) from its next broadcasts.
            self.weights = bytes(payload)

        keys = Keys(self._run)
        self.epsilon = next((r["epsilon"] for r in reversed(self.rows()) if "epsilon" in r),
                            self.epsilon)  # until a status comes
        self._sessions = [open_client(self._router, credentials=str(self._secrets / user))
                          for user in ("learner", SHARED_ACTOR)]
        learner, actor = self._sessions
        learner.declare_subscriber(keys.all_actor_status,
                                   defended(ActorStatus, heard, Rejections("bench")))
        actor.declare_subscriber(keys.weights, lambda sample: took(sample.payload))
        for reply in actor.get(keys.weights_latest, timeout=3.0):  # those already taken
            if reply.ok is not None and self.weights is None:
                took(reply.ok.payload)

    def warm_up(self, warmup_timeout_s: float, wait=lambda: time.sleep(0.5)) -> dict:
        return warmed_up(self.rows, self.n, warmup_timeout_s, self.alive, self.training,
                         self.fill, wait)

    def measure(self, rounds: int, seconds: float,
                warmup_timeout_s: float) -> tuple[list[float], ...]:
        return measure(self.rows, self.n, rounds, seconds, warmup_timeout_s, self.alive,
                       self.training, self.fill)

    def pause(self) -> None:
        """Stops the actors first, the router last: no service is left sending to one that
        has stopped (Zenoh holds a sender back while a receiver stalls)."""
        _signal_sessions([p.pid for p in reversed(self._procs)], signal.SIGSTOP)

    def resume(self) -> None:
        _signal_sessions([p.pid for p in self._procs if p.poll() is None], signal.SIGCONT)


def processes(n: int, rounds: int, seconds: float, warmup_timeout_s: float,
              training: bool = True, shipped: bool = False,
              pinned: bool = False) -> tuple[list[float], ...]:
    """Stack.measure() of a Stack of its own."""
    with Stack(n, training, shipped, pinned) as stack:
        return stack.measure(rounds, seconds, warmup_timeout_s)


def interleaved(n: int, cycles: int, warmup_timeout_s: float) -> tuple[list[tuple], list[tuple]]:
    """The pinned Stack and the pinned baseline's Loops up at once and running in turn, the
    other one paused: a baseline window, then ``cycles`` times a distributed window and a
    baseline window. Returns the baseline windows' figures (Loops.span()) and the
    distributed windows' (within(), the env steps from the actors' statuses: status_rate()).
    The loops start first, alone (browsers starting beside 4 running actors timed out), and
    run for SETTLE_S every KEEP_UP_S through the stack's warm-up: a browser paused through
    all of it would miss its step timeout. From the first baseline window on, the actor
    loops follow the stack's actors: each window they act with the newest weights those
    took and the epsilon they act with (Stack.listen())."""
    with Loops(n, learner=True, pinned=True, follow=True) as loops:
        loops.pause()
        with Stack(n, pinned=True, log_interval_s=ROW_INTERVAL_S) as stack:
            followed = [None]

            def baseline_window(seconds: float = BASELINE_WINDOW_S) -> tuple[float, float, float]:
                stack.pause()
                if stack.weights is not followed[0]:  # the actors' newest, since listen()
                    followed[0] = stack.weights
                    loops.follow(stack.weights, stack.epsilon)
                loops.resume()
                time.sleep(SETTLE_S)
                figures = loops.span(seconds)
                loops.pause()
                stack.resume()
                return figures

            kept_up = [time.monotonic()]

            def keep_loops_up() -> None:
                time.sleep(0.5)
                if time.monotonic() - kept_up[0] > KEEP_UP_S:
                    baseline_window(0.0)
                    kept_up[0] = time.monotonic()

            stack.warm_up(warmup_timeout_s, keep_loops_up)
            stack.listen()

            base, windows = [baseline_window()], []
            for _ in range(cycles):
                since = time.time() + SETTLE_S
                time.sleep(SETTLE_S + STACK_WINDOW_S)
                windows.append((since, time.time()))
                if not stack.alive():
                    raise RuntimeError("a service of the stack exited")
                base.append(baseline_window())
            time.sleep(2 * float(ROW_INTERVAL_S))  # the last window's rows are written
            rows = stack.rows()
            return base, [(status_rate(stack.statuses, n, since, until),
                           *within(rows, since, until)[1:]) for since, until in windows]


# --- the compose stack -----------------------------------------------------------------------

class Compose:
    """docker compose on docker-compose.yml under its own project name; podman's API if needed."""

    def __init__(self) -> None:
        tools = Path(os.environ.get("DINO_TOOLS_VENV", "/var/cache/dino/tools")) / "bin"
        binary = shutil.which("docker-compose") or str(tools / "docker-compose")
        if not Path(binary).exists():
            raise RuntimeError("no docker-compose: run scripts/setup-containers.sh")
        self.cmd = [binary, "-f", str(ROOT / "docker-compose.yml")]
        self.env = {**os.environ, "DINO_PROJECT": f"dinobench{os.getpid()}",
                    "DINO_ROUTER_PORT": free_endpoint().rsplit(":", 1)[1], "DINO_RUN": "bench",
                    "DINO_RESTART": "no", "DINO_LOG_INTERVAL_S": LOG_INTERVAL_S,
                    "DINO_SAMPLES_PER_INSERT": "0", "DINO_SNAPSHOT_INTERVAL_S": "0",
                    "COMPOSE_PARALLEL_LIMIT": "1"}
        # The stack's own credentials, for the containers' user, as its README makes them.
        self._secrets = tempfile.mkdtemp(prefix="dino-secrets-")
        subprocess.run([sys.executable, "-m", "cli", "secrets", "--dir", self._secrets,
                        "--owner", "10001"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        self.env["DINO_SECRETS"] = self._secrets
        self._service = None
        self._folder = None
        if "DOCKER_HOST" not in os.environ:
            self._folder = tempfile.mkdtemp(prefix="dino-podman-")
            sock = Path(self._folder) / "podman.sock"
            self._service = subprocess.Popen(
                ["podman", "system", "service", "--time=0", f"unix://{sock}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            self.env["DOCKER_HOST"] = f"unix://{sock}"
            deadline = time.monotonic() + 30
            while not sock.exists():
                if time.monotonic() > deadline:
                    raise RuntimeError("podman's Docker API did not start")
                time.sleep(0.2)

    def __call__(self, *args: str, check: bool = True, timeout: float = 600) -> str:
        out = subprocess.run([*self.cmd, *args], env=self.env, cwd=ROOT, text=True,
                             timeout=timeout, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        if check and out.returncode != 0:
            raise RuntimeError(f"docker compose {' '.join(args)}: {out.stdout[-3000:]}")
        return out.stdout

    def build(self) -> None:
        """Build (cached after the first time) as the tests do: torch from a local wheel when
        this machine has one, else from DINO_TORCH_INDEX or the PyTorch CPU index."""
        subprocess.run(["bash", "docker/local-context.sh"], cwd=ROOT, check=True)
        if "DINO_TORCH_INDEX" in os.environ:
            self("build", timeout=3600)
            return
        self.env["DINO_TORCH_INDEX"] = ""
        try:
            self("build", timeout=3600)  # a cached torch layer needs no wheel
            return
        except RuntimeError:
            pass
        if subprocess.run(["bash", "docker/local-context.sh", "--wheel"], cwd=ROOT).returncode:
            del self.env["DINO_TORCH_INDEX"]
            self("build", timeout=3600)
            return
        try:
            self("build", timeout=3600)
        finally:
            subprocess.run(["bash", "docker/local-context.sh", "--no-wheel"], cwd=ROOT)

    def close(self) -> None:
        shutil.rmtree(self._secrets, ignore_errors=True)
        if self._service is not None:
            self._service.send_signal(signal.SIGTERM)
            try:
                self._service.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._service.kill()
            shutil.rmtree(self._folder, ignore_errors=True)


def compose_stack(c: Compose, n: int, rounds: int, seconds: float,
                  warmup_timeout_s: float) -> tuple[list[float], ...]:
    c("up", "-d", "--no-build", "--scale", f"actor={n}")
    try:
        path = f"/data/runs/{c.env['DINO_RUN']}/metrics.jsonl"
        return measure(lambda: _rows(c("exec", "-T", "learner", "cat", path, check=False)), n,
                       rounds, seconds, warmup_timeout_s)
    finally:
        c("down", "-v", "--timeout", "15", check=False)


# --- the benchmark ---------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench pipeline", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actors", default="1,2,4", help="actor counts, comma-separated")
    parser.add_argument("--rounds", type=int, default=3, help="spans measured per figure")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of one span")
    parser.add_argument("--warmup-timeout-s", type=float, default=60.0,
                        help="longest wait for the learner to start training before measuring")
    parser.add_argument("--cycles", type=int, default=30,
                        help="pinned distributed windows, each between two baseline windows: "
                             "the target is the median of each one's ratio to the two")
    parser.add_argument("--unpinned", action="store_true",
                        help="measure both layouts unpinned too (the kernel's own split)")
    parser.add_argument("--compose", action="store_true", help="measure the compose stack too")
    args = parser.parse_args(argv)
    counts = [int(a) for a in args.actors.split(",")]

    compose = None
    if args.compose:
        compose = Compose()
        print("bench pipeline: building the images (cached after the first time)", file=sys.stderr)
        compose.build()
    kinds = ("solo", "baseline_pinned", "processes_pinned", "baseline", "processes",
             "no_training", "shipped", "compose")
    steps: dict[str, dict] = {k: {} for k in kinds}
    updates: dict[str, dict] = {k: {} for k in kinds}
    ratio: dict[str, dict] = {k: {} for k in kinds}
    wait: dict[str, dict] = {k: {} for k in kinds}
    length: dict[str, dict] = {k: {} for k in kinds}
    cycle_keeps: dict[str, dict] = {"env_steps": {}, "updates": {}}
    try:
        for n in counts:
            r, s, w = args.rounds, args.seconds, args.warmup_timeout_s
            runs = {"solo": _as_measured(solo(n, r, s))}
            base, dist = interleaved(n, args.cycles, w)
            runs["baseline_pinned"] = _as_measured(tuple(list(f) for f in zip(*base)))
            runs["processes_pinned"] = tuple(list(f) for f in zip(*dist))
            for j, figure in enumerate(("env_steps", "updates")):
                cycle_keeps[figure][str(n)] = sandwiched([b[j] for b in base],
                                                         [d[j] for d in dist])
            if args.unpinned:
                runs["baseline"] = _as_measured(solo(n, r, s, learner=True))
                runs["processes"] = processes(n, r, s, w)
            runs["no_training"] = processes(n, r, s, w, training=False)
            runs["shipped"] = processes(n, r, s, w, shipped=True)
            if compose is not None:
                runs["compose"] = compose_stack(compose, n, r, s, w)
            for kind, (rates, kind_updates, kind_ratios, kind_waits, kind_lengths) in runs.items():
                steps[kind][str(n)] = median(rates)
                if any(kind_updates):
                    updates[kind][str(n)] = median(kind_updates)
                if kind_ratios:
                    ratio[kind][str(n)] = median(kind_ratios)
                if kind_waits:
                    wait[kind][str(n)] = median(kind_waits)
                length[kind][str(n)] = median(kind_lengths)
            print(f"bench pipeline: {n} actor(s): " + ", ".join(
                f"{k} {median(v):.1f} steps/s {[round(x, 1) for x in v]}"
                + (f" ({median(u):.1f} updates/s)" if any(u) else "")
                for k, (v, u, *_) in runs.items()) + f"; pinned, each window keeps {cycle_keeps}",
                file=sys.stderr)
    finally:
        if compose is not None:
            compose.close()

    def share(of: dict, kind: str, base: str) -> dict:
        return {n: round(v / of[base][n], 3) for n, v in of[kind].items() if of[base].get(n)}

    emit({"bench": "pipeline", "unit": "env steps/s, all actors together; updates/s of the learner",
          "rounds": args.rounds, "seconds": args.seconds,
          # What the actor loops act with: solo and the unpinned baseline the network's
          # initial weights and EPSILON, the pinned baseline what the stack's actors do.
          "epsilon": EPSILON, "baseline_pinned_acts_with": "the stack's actors' newest "
                                                           "weights and epsilon",
          "cycles": args.cycles, "window_s": {"baseline": BASELINE_WINDOW_S,
                                              "distributed": STACK_WINDOW_S, "settle": SETTLE_S},
          "env_steps_per_s": {k: v or None for k, v in steps.items()},
          "updates_per_s": {k: v or None for k, v in updates.items()},
          "samples_per_insert": {k: v or None for k, v in ratio.items()},
          # The share of the time the distributed learner waited for a batch: near 0, its
          # gradient steps (its CPU) bound its updates; else batches or the limiter did.
          "learner_batch_wait_fraction": {k: v or None for k, v in wait.items()},
          # Env steps per episode ended: the policies of the layouts differ (the distributed
          # actors' weights are the learner's, changing), and so may their resets per step.
          "env_steps_per_episode": {k: v or None for k, v in length.items()},
          # The target: the distributed system keeps >= 90% of the same work done in one
          # place on the same machine, env steps and updates both, each side on the same CPUs.
          # To 3 places: to 2, a median of 0.8965 read 0.90, a target met that was not.
          "keeps_of_baseline": {f: {n: median(v, 3) for n, v in per_n.items()}
                                for f, per_n in cycle_keeps.items()},
          "keeps_of_baseline_per_cycle": cycle_keeps,
          "keeps_of_baseline_unpinned": {"env_steps": share(steps, "processes", "baseline"),
                                         "updates": share(updates, "processes", "baseline")},
          "pinned_cpus": {k: sorted(v) for k, v in role_cpus(True).items() if v},
          "keeps_of_solo_actors": {k: share(steps, k, "solo")
                                   for k in ("processes", "no_training", "compose") if steps[k]},
          "target_keeps": 0.9})
    return 0


if __name__ == "__main__":
    sys.exit(main())
