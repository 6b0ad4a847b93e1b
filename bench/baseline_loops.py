"""The pipeline benchmark's baseline: the distributed system's work done in one place.
Actor loops (the actor's env and chooser, publishing nothing) and a plain in-process
learner loop, each a process in a session of its own counting its work in shared memory."""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import tempfile
import time
from pathlib import Path

from replay.storage import FrameRing

from .pipeline_figures import Figures, steps_per_episode
from .placement import enter_own_session, role_cpus, signal_sessions

EPSILON = 0.1  # the learner's epsilon_start: what actors use at the start of a run
# The replay capacity of both layouts: the baseline's table and the distributed replay
# (small enough to fill in the warm-up).
TABLE_CAPACITY = 6000
# The slots of a loop's counters in shared memory; VERSION: the weights version an actor
# loop acts with (0: the initial weights).
STEPS, EPISODES, UPDATES, VERSION = range(4)


def _actor_loop(seed: int, cpus, followed, counts, ready, done) -> None:
    """The actor service's env and EpsilonGreedy chooser over the learner's default network.
    ``followed``: None, or a FollowedPolicy's shared(): whenever its version moves, act
    with the weights in its file and its epsilon, as an actor takes new ones."""
    enter_own_session(cpus)  # with its browser, as an actor service's browser is in its session
    import numpy as np
    import torch

    from actor.env import ChromeDinoEnv
    from actor.service import EpsilonGreedy
    from actor.settings import ActorSettings
    from learner.settings import LearnerSettings
    from proto.heap import tune_heap
    from proto.messages import Weights, decode

    tune_heap()  # as the actor service's process has it

    torch.set_num_threads(1)
    actor = ActorSettings()  # the game as the actor service plays it (3 actions, not 2)
    env = ChromeDinoEnv(frame_skip=actor.frame_skip, n_actions=actor.n_actions,
                        max_steps=actor.max_steps or None, transport=actor.transport)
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
    the distributed replay's fill waits for)."""
    from .common import random_table

    return random_table(TABLE_CAPACITY, -(-FrameRing.slots_for(TABLE_CAPACITY) // 32))


def _learner_loop(cpus, counts, ready, done) -> None:
    """The plain learner loop (bench learner's), training flat out on baseline_table()."""
    enter_own_session(cpus)
    import numpy as np

    from learner.settings import LearnerSettings
    from learner.trainer import Trainer, configure_torch
    from proto.heap import tune_heap

    tune_heap()  # as the learner service's process has it

    settings = LearnerSettings(device="cpu")
    table = baseline_table()
    configure_torch(settings)
    trainer, rng = Trainer(settings), np.random.default_rng(0)
    ready.release()
    while not done.is_set():
        trainer.step(table.sample(settings.batch_size, rng, settings.n_step))
        counts[UPDATES] += 1


class FollowedPolicy:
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
        """Only while the loops are paused. A loop paused inside a read of the last file
        goes on reading the file it opened: the new one goes in beside it and replaces it."""
        Path(self.path + ".new").write_bytes(payload)
        os.replace(self.path + ".new", self.path)
        self.epsilon.value = epsilon
        self.version.value += 1

    def close(self) -> None:
        self._folder.cleanup()


class BaselineLoops:
    """``n`` actor loops and, with ``learner``, the plain learner loop; ``pinned``: on the
    CPUs of role_cpus(). pause() stops every session whole (the browsers too), resume()
    continues it. With ``follow``, the actor loops act with the policy given to follow()
    (else with the network's initial weights and EPSILON)."""

    def __init__(self, n: int, learner: bool = False, pinned: bool = False,
                 follow: bool = False) -> None:
        ctx = mp.get_context("spawn")
        cpus = role_cpus(pinned)
        ready, self._done = ctx.Semaphore(0), ctx.Event()
        self._followed = FollowedPolicy(ctx) if follow else None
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

    def __enter__(self) -> "BaselineLoops":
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

    def span(self, seconds: float) -> Figures:
        """The Figures of the next ``seconds`` (no replay: no samples per insert or waits)."""
        before, start = self.counts(), time.perf_counter()
        time.sleep(seconds)
        after, elapsed = self.counts(), time.perf_counter() - start
        steps, episodes, updates = (a - b for a, b in zip(after, before))
        return Figures(steps / elapsed, updates / elapsed, steps_per_episode(steps, episodes))

    def pause(self) -> None:
        signal_sessions([p.pid for p in self._procs], signal.SIGSTOP)

    def resume(self) -> None:
        signal_sessions([p.pid for p in self._procs], signal.SIGCONT)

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


def measure_loops(n: int, rounds: int, seconds: float, learner: bool = False,
                  pinned: bool = False) -> list[Figures]:
    """BaselineLoops.span() over ``rounds`` spans of ``seconds`` of BaselineLoops of their own."""
    with BaselineLoops(n, learner, pinned) as loops:
        return [loops.span(seconds) for _ in range(rounds)]
