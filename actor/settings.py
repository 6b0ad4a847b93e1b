"""Every setting of an actor, in one typed object."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from proto.bounds import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, Range
from proto.messages import MAX_CHUNK_STEPS
from proto.transport import DEFAULT_ROUTER, SHM_MB

Transport = Literal["websocket", "selenium"]
"""How steps reach the browser (actor/browser.py)."""


@dataclass
class ActorSettings:
    router: str = DEFAULT_ROUTER
    """Zenoh router endpoint to connect to."""
    credentials: str = ""
    """File holding this service's user:password, from the run's secrets (runs/<run>/secrets/actor.<id> or actor); empty: connect without (a router with --auth off)."""
    run: str = "dino"
    """Run id: namespaces every key of this run."""
    id: str = ""
    """Actor id, unique in the run (default: <hostname>-<pid>)."""
    frame_skip: Annotated[int, AT_LEAST_ONE] = 4
    """Game frames per action."""
    n_actions: Literal[2, 3] = 3
    """2 (noop, jump) or 3 (noop, jump, duck); must match the learner's."""
    dueling: bool = True
    """The dueling network (as the learner's): weights of any other architecture are refused; must match the learner's."""
    replay_shards: Annotated[int, AT_LEAST_ONE] = 1
    """Shards the run's replay is split into: this actor's chunks go to the one its id falls to (proto/README.md, "Replay shards")."""
    chunk_steps: Annotated[int, Range(1, MAX_CHUNK_STEPS)] = 32
    """Steps per published chunk (an episode's end flushes the chunk early)."""
    unacked_mb: Annotated[int, NON_NEGATIVE] = 64
    """MB of published chunks (their frames compressed, a few KB each) kept until the replay acknowledges that it holds them, to send again after a replay's or router's restart; past it the oldest are given up, and counted (0: keep none, send none again)."""
    epsilon: Annotated[float, FRACTION] = 0.1
    """Epsilon used until the learner's first progress message arrives."""
    max_steps: Annotated[int, NON_NEGATIVE] = 0
    """Truncate episodes after this many steps (0: no cap)."""
    seed: int = -1
    """Seed of the game and of exploration (-1: derived from the actor id)."""
    shm_mb: Annotated[int, NON_NEGATIVE] = SHM_MB
    """MB of shared memory that this service's large messages (chunks) go through to clients on its host, uncopied by the router (0: over TCP like the rest)."""
    transport: Transport = "websocket"
    """How steps reach the browser: websocket (DevTools, fast) or selenium (execute_script)."""
