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

    def __init__(self, run_dir: Path, now: float) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / "metrics.jsonl"
        self._file = self.path.open("a", buffering=1)  # a resumed run appends
        self._episodes = (run_dir / "episodes.jsonl").open("a", buffering=1)
        self._tb = SummaryWriter(log_dir=str(run_dir))
        self._started = now
        self._prev: dict | None = None  # the baseline: counters at the end of the last window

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

    def evaluation(self, figures: dict, env_steps: int) -> None:
        """An evaluation round's scalars, at the run's env steps when it was answered."""
        self._tb.add_scalar("eval/episodic_return", figures["eval_score_mean"], env_steps)
        self._tb.add_scalar("eval/episode_length", figures["eval_length_mean"], env_steps)
        self._tb.add_scalar("eval/at_cap", figures["eval_at_cap"], env_steps)

    def record(self, now: float, counters: dict) -> dict:
        """Write the row of the window since the previous call; returns the row.

        Rates need a baseline of counters heard from the fleet: until the replay's stats
        have arrived once (after a start or restart), a row is ``partial``, its rates null.
        """
        prev = self._prev
        row = {"time": round(now, 3), **counters, "partial": prev is None}
        window = max(now - (prev["time"] if prev else self._started), 1e-9)
        row["window_s"] = round(window, 3)
        for counter, rate in RATES.items():
            row[rate] = round((counters[counter] - prev[counter]) / window, 2) if prev else None
        inserted = counters["transitions"] - prev["transitions"] if prev else 0
        # The ratio the replay's rate limiter holds: its own sampled counter per insert.
        row["samples_per_insert"] = (
            round((counters["replay_sampled"] - prev["replay_sampled"]) / inserted, 3)
            if inserted > 0 else None)
        # The share of the window the training loop waited for batches (the replay's rate
        # limiter holding it back, or batches slower than its gradient steps).
        row["batch_wait_fraction"] = (
            round((counters["batch_wait_s"] - prev["batch_wait_s"]) / window, 3) if prev else None)
        # Each replay shard's inserts over the window, from its own counter.
        before = prev["replay_shards"] if prev else {}
        for i, shard in row["replay_shards"].items():
            shard["inserts_per_s"] = (round((shard["inserted"] - before[i]["inserted"]) / window, 2)
                                      if i in before else None)
        if counters["replay_heard"]:
            self._prev = {"time": now, **{k: counters[k] for k in
                                          (*RATES, "replay_sampled", "batch_wait_s",
                                           "replay_shards")}}
        self._file.write(json.dumps(row) + "\n")
        self._scalars(row)
        log.info(
            "%.0fs window%s | env %s steps/s (%d total) | replay in %s/s size %d | "
            "updates %s/s (%d, waiting for batches %s%%) | samples %s/s (%s per insert) | "
            "episodes %d score mean10 %s max %d | eps %.4f | loss %s | weights v%d lag %s | "
            "actors %d | chunks lost %d dup %d resent %d late %d | transitions lost %d",
            window, " (partial: no baseline yet)" if row["partial"] else "",
            _fmt(row["env_steps_per_s"]), row["env_steps"], _fmt(row["transitions_per_s"]),
            row["replay_size"], _fmt(row["updates_per_s"]), row["updates"],
            _fmt(None if row["batch_wait_fraction"] is None else 100 * row["batch_wait_fraction"], 0),
            _fmt(row["samples_per_s"]), _fmt(row["samples_per_insert"], 2), row["episodes"],
            _fmt(row["score_mean10"]), row["score_max"], row["epsilon"], _fmt(row["loss"], 5),
            row["weights_version"], _fmt(row["policy_lag"], 0), row["actors_alive"],
            row["replay_lost_chunks"], row["replay_duplicated_chunks"],
            row["replay_resent_chunks"], row["replay_late_chunks"], row["replay_lost_transitions"])
        if len(row["replay_shards"]) > 1:
            log.info("%.0fs window | replay shards: %s", window, " | ".join(
                f"{i}: size {sh['size']} in {_fmt(sh['inserts_per_s'])}/s"
                + ("" if sh["answering"] else " (not answering)")
                for i, sh in row["replay_shards"].items()))
        return row

    def _scalars(self, row: dict) -> None:
        step = row["env_steps"]
        for tag, key in (("charts/SPS", "env_steps_per_s"), ("charts/epsilon", "epsilon"),
                         ("losses/td_loss", "loss"), ("losses/q_values", "q_values"),
                         ("replay/size", "replay_size"),
                         ("replay/samples_per_insert", "samples_per_insert"),
                         ("weights/policy_lag", "policy_lag"),
                         ("charts/updates_per_s", "updates_per_s"),
                         ("charts/batch_wait_fraction", "batch_wait_fraction")):
            if row.get(key) is not None:
                self._tb.add_scalar(tag, row[key], step)
        self._tb.flush()

    def close(self) -> None:
        self._file.close()
        self._episodes.close()
        self._tb.close()


def _fmt(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
