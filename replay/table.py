"""A replay table (as in Reverb): storage and its selector together, and their snapshot."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from proto.messages import Batch

from .selectors import Prioritized, Uniform
from .storage import FrameRing, empty_batch


class Table:
    """Transitions stored in a ``FrameRing``, drawn by a uniform or prioritized selector."""

    def __init__(self, capacity: int, headroom: int | None = None, prioritized: bool = False,
                 alpha: float = 0.6) -> None:
        self.ring = FrameRing(capacity, headroom)
        self.selector = Prioritized(self.ring, alpha) if prioritized else Uniform(self.ring)
        self.ring.listener = self.selector
        self.alpha = alpha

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
        return self.ring.add(*args, **kwargs)

    def sample(self, batch: int, rng: np.random.Generator, n_step: int = 1) -> Batch:
        """``batch`` transitions of up to ``n_step`` steps, drawn with replacement; empty if
        none are held."""
        if self.ring.size == 0 or batch <= 0:
            return empty_batch(n_step)
        slots, probs = self.selector.draw(batch, rng)
        return self.ring.gather(slots, n_step, probs, self.prioritized)

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        """Set the priorities of transitions still held; returns how many were."""
        return self.selector.update(ids, priorities)

    def save(self, path: Path, extra: dict) -> None:
        """Write everything to ``path`` atomically (a temporary file, then a rename)."""
        ring_meta, arrays = self.ring.state()
        sel_meta, sel_arrays = self.selector.state()
        meta = {**ring_meta, "prioritized": self.prioritized, "alpha": self.alpha,
                "max_priority": sel_meta.get("max_priority", 1.0), "extra": extra}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays,
                     **sel_arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def load(self, path: Path) -> dict:
        """Restore a snapshot written by ``save`` into this (empty) table; returns its extra."""
        with np.load(path) as data:
            meta = json.loads(data["meta"].tobytes())
            if (meta["capacity"], meta["prioritized"]) != (self.capacity, self.prioritized):
                raise ValueError(
                    f"snapshot holds capacity {meta['capacity']} (prioritized: "
                    f"{meta['prioritized']}), this replay {self.capacity} (prioritized: "
                    f"{self.prioritized})")
            self.ring.restore(meta, data)
            self.selector.restore(meta, data)
        return meta["extra"]
