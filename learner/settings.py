"""Every setting of the learner, in one typed object: the defaults are the best configuration
measured (docs/results.md); the paper's values are in the docstrings and `--preset paper`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal, get_args

from proto.bounds import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, Range
from proto.messages import MAX_BATCH, MAX_EVAL_EPISODES, MAX_N_STEP
from proto.runs import ResumeMode
from proto.transport import DEFAULT_ROUTER, SHM_MB

Algo = Literal["dqn", "ddqn", "esarsa"]
ALGOS = get_args(Algo)


@dataclass
class LearnerSettings:
    router: str = DEFAULT_ROUTER
    """Zenoh router endpoint to connect to."""
    credentials: str = ""
    """File holding this service's user:password, from the run's secrets (runs/<run>/secrets/learner); empty: connect without (a router with --auth off)."""
    run: str = "dino"
    """Run id: namespaces every key, and names the folder runs/<run>/ of logs."""
    runs_dir: str = "runs"
    """Folder under which runs/<run>/metrics.jsonl is written."""
    algo: Algo = "ddqn"
    """Update rule: dqn (max target), ddqn (online argmax, target evaluates), esarsa (expectation under epsilon-greedy)."""
    dueling: bool = True
    """Dueling heads (separate state value and action advantages) on the same trunk."""
    n_actions: Literal[2, 3] = 3
    """Actions the network scores: 2 (noop, jump; the paper's) or 3 (noop, jump, duck: ducks on the ground, falls fast in the air)."""
    replay_shards: Annotated[int, AT_LEAST_ONE] = 1
    """Shards the run's replay is split into: each batch comes from one, drawn in proportion to their sizes, and its priorities go back to it."""
    batch_size: Annotated[int, Range(1, MAX_BATCH)] = 32
    """Transitions per gradient step (the paper: 16)."""
    lr: Annotated[float, POSITIVE] = 1e-4
    """Adam learning rate (the paper: 1e-4)."""
    gamma: Annotated[float, FRACTION] = 0.99
    """Discount factor (the paper: 0.99)."""
    n_step: Annotated[int, Range(1, MAX_N_STEP)] = 3
    """Steps per return: n sums n rewards before bootstrapping (the paper: 1, the one-step target)."""
    beta: Annotated[float, FRACTION] = 0.4
    """Importance-sampling exponent for batches from a prioritized replay (1: full correction)."""
    priority_eps: Annotated[float, POSITIVE] = 1e-3
    """Added to |TD error| so that no transition's priority becomes zero."""
    loss: Literal["mse", "huber"] = "mse"
    """TD loss: mse (the paper's) or huber (smooth L1)."""
    max_grad_norm: Annotated[float, NON_NEGATIVE] = 0.0
    """Clip the gradient's global norm to this value (0: no clipping)."""
    target_sync: Annotated[int, AT_LEAST_ONE] = 1_000
    """Gradient steps between two copies of the online network into the target network."""
    epsilon_start: Annotated[float, FRACTION] = 0.1
    """Exploration epsilon at the start of the run."""
    epsilon_final: Annotated[float, FRACTION] = 0.0001
    """Exploration epsilon once the annealing is over."""
    explore_steps: Annotated[int, NON_NEGATIVE] = 100_000
    """Environment steps over which epsilon is annealed linearly (the paper's EXPLORE)."""
    weights_every: Annotated[int, AT_LEAST_ONE] = 50
    """Gradient steps between two weight broadcasts."""
    prefetch: Annotated[int, AT_LEAST_ONE] = 4
    """Batches requested ahead of training, so the learner never waits on the network."""
    batches_per_request: Annotated[int, Range(1, MAX_BATCH)] = 2
    """Batches drawn by one request to the replay, so that a round trip's fixed cost is shared by that many gradient steps (at most 512 transitions a request: fewer when batch_size is large)."""
    total_env_steps: Annotated[int, NON_NEGATIVE] = 0
    """Stop the run (checkpoint, then exit 0) once the actors have made this many env steps (0: never)."""
    log_interval_s: Annotated[float, POSITIVE] = 10.0
    """Seconds between two lines of the learner log (and rows of metrics.jsonl)."""
    checkpoint_every: Annotated[int, AT_LEAST_ONE] = 5_000
    """Gradient steps between two checkpoints (one is also written on SIGTERM)."""
    checkpoint_interval_s: Annotated[float, NON_NEGATIVE] = 60.0
    """Seconds between two checkpoints, whatever the updates: a kill loses at most this much training (0: off)."""
    eval_interval_s: Annotated[float, NON_NEGATIVE] = 120.0
    """Seconds of wall time from one evaluation round's end (or the start) to the next: greedy episodes on fixed seeds played by one actor, the best round's weights kept in runs/<run>/best/ (0: no evaluation)."""
    eval_episodes: Annotated[int, Range(1, MAX_EVAL_EPISODES)] = 5
    """Episodes per evaluation round."""
    eval_seed: Annotated[int, NON_NEGATIVE] = 2000
    """Episode i of a round is played from game seed eval_seed + i (dino eval's report uses 1000-1019)."""
    eval_max_steps: Annotated[int, AT_LEAST_ONE] = 10_000
    """Each evaluation episode is truncated after this many steps."""
    eval_timeout_s: Annotated[float, POSITIVE] = 1_800.0
    """A round not answered in this many seconds is given up (as one whose actor left), and the next is asked."""
    resume: ResumeMode = "no"
    """Continue the run from runs/<run>/checkpoints/ (counters, versions, optimizer): no, yes, or auto (where a checkpoint is there)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to train: auto (a GPU where present, else the CPU), cpu or cuda."""
    shm_mb: Annotated[int, NON_NEGATIVE] = SHM_MB
    """MB of shared memory that this service's large messages (weights) go through to clients on its host, uncopied by the router (0: over TCP like the rest)."""
    torch_threads: Annotated[int, AT_LEAST_ONE] = 1
    """CPU threads for torch (actors and browsers need the other cores)."""
    seed: int = 0
    """Seed of the network's initial weights."""


def epsilon_at(settings: LearnerSettings, env_steps: int) -> float:
    """Linear annealing from epsilon_start to epsilon_final over explore_steps env steps."""
    frac = min(1.0, env_steps / max(1, settings.explore_steps))
    return settings.epsilon_start + frac * (settings.epsilon_final - settings.epsilon_start)


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name
