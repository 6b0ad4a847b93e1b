"""The distributed system on this machine: `dino router`, `dino replay`, `dino learner` and
N `dino actor` processes, each a session of its own; its metrics rows, the actors' statuses
and newest weights as they arrive, and pausing it whole with SIGSTOP."""
from __future__ import annotations

import signal
import tempfile
import time
from pathlib import Path

from proto.access import SHARED_ACTOR, USERS, actor_user, ensure_secrets, secrets_dir
from proto.keys import Keys
from proto.messages import ActorStatus
from proto.rejections import Rejections, defended
from proto.transport import open_client
from replay.storage import FrameRing

from .baseline_loops import EPSILON, TABLE_CAPACITY
from .common import free_endpoint, spawn, stop
from .metrics_spans import MetricsTail, measure_metrics_spans, wait_for_warm_row
from .pipeline_figures import Figures
from .placement import role_cpus, signal_sessions

NEVER = 10**9  # a replay min size no run reaches: no batch is ever served
# The learner's log interval: each costs it a metrics row, TensorBoard scalars and a heap
# trim, so it is no shorter than the spans (--seconds) need.
LOG_INTERVAL_S = "5"


class ServiceStack:
    """The services, authenticated as `dino up` runs them; the replay with rate limiting
    off (--samples-per-insert 0) and the baseline table's capacity.
    ``training=False``: the replay never holds enough to serve a batch, so the learner
    takes no gradient step: the pipeline's cost alone.
    ``shipped``: the replay's default rate limiter and capacity, as `dino up` runs it (else
    warm_up() waits for its ring to be written through once, as the baseline's table was).
    ``pinned``: each service on the CPUs of role_cpus().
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

    def __enter__(self) -> "ServiceStack":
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
        steps) in ``statuses`` and the epsilon the actors act with in ``epsilon``, heard with
        the learner's user; and the newest weights the actors take, a Weights payload, in
        ``weights``, heard with the actors' shared user."""
        def heard(msg: ActorStatus, _where: str) -> None:
            self.statuses.append((time.time(), msg.actor, msg.env_steps))
            self.epsilon = msg.epsilon

        def took(payload) -> None:
            # A copy: a payload held in the learner's shared memory would keep part of its
            # pool from its next broadcasts.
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
        return wait_for_warm_row(self.rows, self.n, warmup_timeout_s, self.alive,
                                 self.training, self.fill, wait)

    def measure(self, rounds: int, seconds: float, warmup_timeout_s: float) -> list[Figures]:
        return measure_metrics_spans(self.rows, self.n, rounds, seconds, warmup_timeout_s,
                                     self.alive, self.training, self.fill)

    def pause(self) -> None:
        """The actors first, the router last: no service is left sending to one that has
        stopped (Zenoh holds a sender back while a receiver stalls)."""
        signal_sessions([p.pid for p in reversed(self._procs)], signal.SIGSTOP)

    def resume(self) -> None:
        signal_sessions([p.pid for p in self._procs if p.poll() is None], signal.SIGCONT)


def measure_stack(n: int, rounds: int, seconds: float, warmup_timeout_s: float,
                  training: bool = True, shipped: bool = False,
                  pinned: bool = False) -> list[Figures]:
    """ServiceStack.measure() of a ServiceStack of its own."""
    with ServiceStack(n, training, shipped, pinned) as stack:
        return stack.measure(rounds, seconds, warmup_timeout_s)
