"""The learner log: rates computed from cumulative counters over a stated window."""
from __future__ import annotations

import json
import logging
from pathlib import Path

log = logging.getLogger("learner")

RATES = {"env_steps": "env_steps_per_s", "transitions": "transitions_per_s",
         "updates": "updates_per_s", "samples": "samples_per_s"}


class MetricsLog:
    """Turns counter snapshots into one log line and one metrics.jsonl row per window."""

    def __init__(self, path: Path, now: float, counters: dict) -> None:
        """``counters`` at time ``now`` are the baseline of the first window."""
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("a", buffering=1)
        self._prev = {"time": now, **{k: counters[k] for k in RATES}}

    def record(self, now: float, counters: dict) -> dict:
        """Write a row for the window since the previous call; returns the row."""
        row = {"time": round(now, 3), **counters}
        prev = self._prev
        window = max(now - prev["time"], 1e-9)
        row["window_s"] = round(window, 3)
        for counter, rate in RATES.items():
            row[rate] = round((counters[counter] - prev[counter]) / window, 2)
        self._prev = {"time": now, **{k: counters[k] for k in RATES}}
        self._file.write(json.dumps(row) + "\n")
        log.info(
            "%.0fs window | env %.1f steps/s (%d total) | replay in %.1f/s size %d | "
            "updates %.1f/s (%d) | samples %.1f/s | episodes %d score mean10 %s max %d | "
            "eps %.4f | loss %s | weights v%d | actors %d",
            window, row["env_steps_per_s"], row["env_steps"], row["transitions_per_s"],
            row["replay_size"], row["updates_per_s"], row["updates"], row["samples_per_s"],
            row["episodes"], _fmt(row["score_mean10"]), row["score_max"], row["epsilon"],
            _fmt(row["loss"], 5), row["weights_version"], row["actors_alive"])
        return row

    def close(self) -> None:
        self._file.close()


def _fmt(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
