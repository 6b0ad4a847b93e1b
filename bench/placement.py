"""Where the pipeline benchmark's processes run: their CPUs, their sessions, and pausing
a session whole with SIGSTOP."""
from __future__ import annotations

import os


def role_cpus(pinned: bool) -> dict[str, set[int] | None]:
    """The CPUs of each side: with ``pinned`` (and 2 CPUs or more) the learner on the first,
    the replay beside it (most of its work, drawing batches, is what the baseline's learner
    does on its own CPU), the actors on the others; else any. The router runs anywhere."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pinned or len(cpus) < 2:
        return {"learner": None, "replay": None, "actor": None}
    return {"learner": {cpus[0]}, "replay": {cpus[0]}, "actor": set(cpus[1:])}


def enter_own_session(cpus: set[int] | None) -> None:
    """Start a session of its own, as `dino up` and spawn() start each service: autogroup
    scheduling shares the cores between sessions first, so the baseline's loops must be
    shared out as the services are, or the comparison measures the scheduler. With
    ``cpus``, run only on those (before a browser starts: it inherits them)."""
    os.setsid()
    if cpus is not None:
        os.sched_setaffinity(0, cpus)


def signal_sessions(pids: list[int], sig: int) -> None:
    """``sig`` to the session each of ``pids`` leads: it and what it started (a browser)."""
    for pid in pids:
        os.killpg(pid, sig)
