"""Every setting of the replay service, in one typed object."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from proto.bounds import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, Range
from proto.runs import ResumeMode
from proto.transport import DEFAULT_ROUTER, SHM_MB


@dataclass
class ReplaySettings:
    router: str = DEFAULT_ROUTER
    """Zenoh router endpoint to connect to."""
    credentials: str = ""
    """File holding this service's user:password, from the run's secrets (runs/<run>/secrets/replay); empty: connect without (a router with --auth off)."""
    run: str = "dino"
    """Run id: namespaces every key of this run, and names runs/<run>/replay/."""
    runs_dir: str = "runs"
    """Folder under which runs/<run>/replay/<shard>/replay.npz snapshots are written."""
    shard: Annotated[int, NON_NEGATIVE] = 0
    """This replay's shard, 0 .. shards - 1: it takes the chunks of the actors whose ids fall to it (proto/README.md, "Replay shards") and keeps its own storage, rate limiter and snapshot."""
    shards: Annotated[int, AT_LEAST_ONE] = 1
    """Shards the run's replay is split into (each a replay process)."""
    capacity: Annotated[int, AT_LEAST_ONE] = 500_000
    """Transitions kept (by this shard; 7.3 KB each, 3.66 GB at 500,000); the oldest are evicted first. A smaller one forgets the early game after one long episode (docs/results.md, "After a long episode"; the paper's is 50,000)."""
    min_size: Annotated[int, AT_LEAST_ONE] = 1_000
    """No batch is served before this many transitions are stored (the paper's OBSERVATION)."""
    samples_per_insert: Annotated[float, NON_NEGATIVE] = 2.0
    """Transitions sampled per transition inserted, kept by slowing whichever side is ahead (0: off; the paper trained 16 per step)."""
    rate_tolerance: Annotated[float, POSITIVE] = 2_000.0
    """How many inserts' worth of samples either side may run ahead before it waits."""
    prioritized: bool = False
    """Sample in proportion to priority ** alpha (priorities sent by the learner) instead of uniformly."""
    alpha: Annotated[float, NON_NEGATIVE] = 0.6
    """Priority exponent of prioritized sampling (0: uniform)."""
    snapshot_interval_s: Annotated[float, NON_NEGATIVE] = 600.0
    """Seconds between two snapshots to disk (one is also written on SIGTERM; 0: never)."""
    log_flush_s: Annotated[float, Range(0.0, 1.0)] = 0.25
    """Seconds between two writes (and fsyncs) of runs/<run>/replay/chunks.log, the log of every chunk stored since the last snapshot; a chunk is acknowledged to its actor once written (0: no log: acknowledged once stored, and a crash loses what came since the snapshot; no log either without snapshots)."""
    log_max_mb: Annotated[int, AT_LEAST_ONE] = 256
    """MB the chunk log may hold: past it a snapshot is written, which empties it."""
    resume: ResumeMode = "no"
    """Reload runs/<run>/replay/<shard>/replay.npz, and the chunks of chunks.log after it, at start: no, yes, or auto (where either is there)."""
    seed: int = 0
    """Seed of the sampler."""
    stats_interval_s: Annotated[float, POSITIVE] = 1.0
    """Seconds between two published stats messages."""
    shm_mb: Annotated[int, NON_NEGATIVE] = SHM_MB
    """MB of shared memory that this service's large messages (batches) go through to clients on its host, uncopied by the router (0: over TCP like the rest)."""
