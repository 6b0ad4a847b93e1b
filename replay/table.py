"""A replay table (as in Reverb): storage, its selector and its rate limiter together, and
their snapshot."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from proto.messages import Batch

from .rate_limiter import SampleToInsertRatio
from .selectors import Prioritized, Selector, Uniform
from .storage import FrameRing, empty_batch


class Table:
    """Transitions stored in a ``FrameRing``, drawn by a uniform or prioritized selector, at
    the pace its rate limiter allows (by default none: every request is served).

    It counts the transitions inserted and sampled over its life (a snapshot keeps them),
    and the requests its limiter told to wait.
    """

    def __init__(self, capacity: int, headroom: int | None = None, prioritized: bool = False,
                 alpha: float = 0.6, limiter: SampleToInsertRatio | None = None) -> None:
        self.ring = FrameRing(capacity, headroom)
        self.selector: Selector = Prioritized(self.ring, alpha) if prioritized else Uniform(self.ring)
        self.limiter = limiter or SampleToInsertRatio.unlimited()
        self.alpha = alpha
        self.inserted = 0
        self.sampled = 0
        self.waits = {"sample": 0, "insert": 0}  # requests the rate limiter told to wait

    @property
    def capacity(self) -> int:
        return self.ring.capacity

    @property
    def size(self) -> int:
        return self.ring.size

    @property
    def prioritized(self) -> bool:
        return self.selector.prioritized

    def add(self, *args, **kwargs) -> int:
        """Store one chunk (``FrameRing.add``); returns the transitions added."""
        written = self.ring.add(*args, **kwargs)
        self.selector.freed(written.freed_before)
        self.selector.inserted(written.slots, written.transitions)
        self.selector.freed(written.freed_after)
        self.inserted += written.added
        return written.added

    def can_insert(self, steps: int) -> bool:
        """Whether the rate limiter lets ``steps`` more transitions in now."""
        granted = self.limiter.can_insert(self.size, self.inserted, self.sampled, steps)
        self.waits["insert"] += not granted
        return granted

    def sample(self, batch: int, rng: np.random.Generator, n_step: int = 1) -> Batch:
        """``batch`` transitions of up to ``n_step`` steps, drawn with replacement; an empty
        batch whose status says why where the rate limiter holds it back, or where none
        are held."""
        size = self.size
        if not self.limiter.can_sample(size, self.inserted, self.sampled, batch):
            status = "min_size" if size < self.limiter.min_size else "rate_limited"
            self.waits["sample"] += status == "rate_limited"
            return empty_batch(n_step, status)
        if size == 0 or batch <= 0:
            return empty_batch(n_step)
        slots, probs = self.selector.draw(batch, rng)
        drawn = self.ring.gather(slots, n_step, probs, self.prioritized)
        self.sampled += len(drawn)
        return drawn

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        """Set the priorities of transitions still held; returns how many were."""
        return self.selector.update(ids, priorities)

    def save(self, path: Path, extra: dict) -> None:
        """Write everything to ``path`` atomically (a temporary file, then a rename)."""
        ring_meta, arrays = self.ring.state()
        sel_meta, sel_arrays = self.selector.state()
        meta = {**ring_meta, "prioritized": self.prioritized, "alpha": self.alpha,
                "max_priority": sel_meta.get("max_priority", 1.0),
                "extra": {**extra, "inserted": self.inserted, "sampled": self.sampled}}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays,
                     **sel_arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def load(self, path: Path) -> dict:
        """Restore a snapshot written by ``save`` into this (empty) table, its counters too;
        returns the extra it was saved with."""
        with np.load(path) as data:
            meta = json.loads(data["meta"].tobytes())
            if (meta["capacity"], meta["prioritized"]) != (self.capacity, self.prioritized):
                raise ValueError(
                    f"snapshot holds capacity {meta['capacity']} (prioritized: "
                    f"{meta['prioritized']}), this replay {self.capacity} (prioritized: "
                    f"{self.prioritized})")
            self.ring.restore(meta, data)
            self.selector.restore(meta, data)
        extra = dict(meta["extra"])
        self.inserted, self.sampled = extra.pop("inserted"), extra.pop("sampled")
        return extra
