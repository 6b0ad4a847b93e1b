"""The learner log: rates computed from cumulative counters over a stated window.

Each window gives one human-readable line, one row of ``metrics.jsonl`` and the same
figures as TensorBoard scalars under fixed names, beside the jsonl file.
"""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter

log = logging.getLogger("learner")

RATES = {"env_steps": "env_steps_per_s", "transitions": "transitions_per_s",
         "updates": "updates_per_s", "samples": "samples_per_s"}


class MetricsLog:
    """Turns counter snapshots into one log line, a metrics.jsonl row and TensorBoard scalars."""

    def __init__(self, run_dir: Path, now: float, counters: dict) -> None:
        """``counters`` at time ``now`` are the baseline of the first window."""
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / "metrics.jsonl"
        self._file = self.path.open("a", buffering=1)  # a resumed run appends
        self._episodes = (run_dir / "episodes.jsonl").open("a", buffering=1)
        self._tb = SummaryWriter(log_dir=str(run_dir))
        self._prev = {"time": now, **{k: counters[k] for k in RATES}}

    def settings(self, settings) -> None:
        rows = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(settings).items())
        self._tb.add_text("settings", f"|setting|value|\n|-|-|\n{rows}")

    def episodes(self, episodes: list[dict]) -> None:
        """One episodes.jsonl row per finished episode (with the run's env steps when it
        arrived), and its score and length in TensorBoard."""
        for e in episodes:
            self._episodes.write(json.dumps(e) + "\n")
            self._tb.add_scalar("charts/episodic_return", e["score"], e["env_steps"])
            self._tb.add_scalar("charts/episode_length", e["length"], e["env_steps"])

    def record(self, now: float, counters: dict) -> dict:
        """Write the row of the window since the previous call; returns the row."""
        row = {"time": round(now, 3), **counters}
        prev = self._prev
        window = max(now - prev["time"], 1e-9)
        row["window_s"] = round(window, 3)
        for counter, rate in RATES.items():
            row[rate] = round((counters[counter] - prev[counter]) / window, 2)
        inserted = counters["transitions"] - prev["transitions"]
        row["samples_per_insert"] = (round((counters["samples"] - prev["samples"]) / inserted, 3)
                                     if inserted > 0 else None)
        self._prev = {"time": now, **{k: counters[k] for k in RATES}}
        self._file.write(json.dumps(row) + "\n")
        self._scalars(row)
        log.info(
            "%.0fs window | env %.1f steps/s (%d total) | replay in %.1f/s size %d | "
            "updates %.1f/s (%d) | samples %.1f/s (%s per insert) | episodes %d score mean10 %s "
            "max %d | eps %.4f | loss %s | weights v%d lag %s | actors %d | "
            "chunks lost %d dup %d late %d",
            window, row["env_steps_per_s"], row["env_steps"], row["transitions_per_s"],
            row["replay_size"], row["updates_per_s"], row["updates"], row["samples_per_s"],
            _fmt(row["samples_per_insert"], 2), row["episodes"], _fmt(row["score_mean10"]),
            row["score_max"], row["epsilon"], _fmt(row["loss"], 5), row["weights_version"],
            _fmt(row["policy_lag"], 0), row["actors_alive"], row["replay_lost_chunks"],
            row["replay_duplicated_chunks"], row["replay_late_chunks"])
        return row

    def _scalars(self, row: dict) -> None:
        step = row["env_steps"]
        for tag, key in (("charts/SPS", "env_steps_per_s"), ("charts/epsilon", "epsilon"),
                         ("losses/td_loss", "loss"), ("losses/q_values", "q_values"),
                         ("replay/size", "replay_size"),
                         ("replay/samples_per_insert", "samples_per_insert"),
                         ("weights/policy_lag", "policy_lag"),
                         ("charts/updates_per_s", "updates_per_s")):
            if row.get(key) is not None:
                self._tb.add_scalar(tag, row[key], step)
        self._tb.flush()

    def close(self) -> None:
        self._file.close()
        self._episodes.close()
        self._tb.close()


def _fmt(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
