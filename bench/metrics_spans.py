"""The distributed system's figures from the learner's metrics.jsonl: its rows read as
they grow, a warm-up that waits for the actors, training and the replay's fill, then
Figures over consecutive spans."""
from __future__ import annotations

import json
import time
from pathlib import Path

from .pipeline_figures import Figures, rates_between_rows


def parse_rows(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip().startswith("{")]


class MetricsTail:
    """The rows of a growing metrics.jsonl, each line parsed once: the benchmark reads
    twice a second, and parsing the whole file each time would cost the CPU it measures."""

    def __init__(self, path: Path) -> None:
        self._path, self._offset, self._rows = path, 0, []

    def __call__(self) -> list[dict]:
        if self._path.exists():
            with self._path.open("rb") as f:
                f.seek(self._offset)
                text = f.read()
            whole = text[:text.rfind(b"\n") + 1]  # a line still being written waits
            self._offset += len(whole)
            self._rows += parse_rows(whole.decode())
        return self._rows


def wait_for_warm_row(rows, n: int, warmup_timeout_s: float, alive=lambda: True,
                      training: bool = True, fill: int = 0,
                      wait=lambda: time.sleep(0.5)) -> dict:
    """The first row at which ``n`` actors are alive, steps grow, the replay has inserted
    ``fill`` transitions and (``training``) the learner trains, or the last row with the
    actors stepping once ``warmup_timeout_s`` has passed; ``wait()`` between two looks."""
    deadline = time.monotonic() + warmup_timeout_s
    while True:
        if not alive():
            raise RuntimeError("a service of the stack exited during warm-up")
        up = [r for r in rows() if r.get("actors_alive") == n and r.get("env_steps", 0) > 0]
        ready = up and (not training or up[-1].get("updates", 0) > 0) \
            and up[-1].get("transitions", 0) >= fill
        if up and (ready or time.monotonic() > deadline):
            return up[-1]
        if time.monotonic() > deadline + 120:
            raise RuntimeError(f"{n} actor(s) never stepped; last rows: {rows()[-2:]}")
        wait()


def measure_metrics_spans(rows, n: int, rounds: int, seconds: float, warmup_timeout_s: float,
                          alive=lambda: True, training: bool = True,
                          fill: int = 0) -> list[Figures]:
    """rates_between_rows() over ``rounds`` consecutive spans of ``seconds`` of the metrics
    rows ``rows()`` returns, the first starting at wait_for_warm_row()."""
    start = wait_for_warm_row(rows, n, warmup_timeout_s, alive, training, fill)
    spans: list[Figures] = []
    while len(spans) < rounds:
        time.sleep(0.5)
        if not alive():
            raise RuntimeError("a service of the stack exited")
        later = [r for r in rows() if r["time"] >= start["time"] + seconds]
        if later:
            spans.append(rates_between_rows(start, later[0]))
            start = later[0]
    return spans
