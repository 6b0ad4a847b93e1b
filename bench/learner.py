"""``dino bench learner``: the learner service fed by the replay over Zenoh, against a plain
in-process loop on the same network, batch and machine, measured in the same run.

Plain loop: sample a batch from a replay Table in this process and take a gradient step.
Both sides train the same LearnerSettings (the learner's defaults but for the flags here),
on the same device; the caller's DINO_* variables reach neither.
Service: ``dino learner`` pulling prefetched batches from ``dino replay`` through a Zenoh
router; its updates/s come from its own metrics.jsonl (counters over a stated window).
Rounds alternate plain and service; medians are reported. On a shared machine the wall
clock swings with other load, so each side is also given per CPU second it used (the
service: router + replay + learner together), which the neighbours' load does not move.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from cli.flags import to_flags
from learner.settings import LearnerSettings, resolve_device
from learner.trainer import Trainer, configure_torch
from proto.heap import tune_heap

from .common import (cpu_s, emit, fill_replay, free_endpoint, median, random_table, spawn,
                     stop)


def plain_updates_per_s(seconds: float, transitions: int, settings: LearnerSettings) -> tuple[float, float]:
    """(updates per wall second, updates per CPU second) of the in-process loop."""
    configure_torch(settings)
    table = random_table(transitions + 1000, transitions // 32 + 1)
    trainer = Trainer(settings)
    rng = np.random.default_rng(0)
    batch, n_step = settings.batch_size, settings.n_step
    for _ in range(5):
        trainer.step(table.sample(batch, rng, n_step))  # warm-up
    start, cpu, n = time.perf_counter(), time.process_time(), 0
    while time.perf_counter() - start < seconds:
        trainer.step(table.sample(batch, rng, n_step))
        n += 1
    return n / (time.perf_counter() - start), n / (time.process_time() - cpu)


def service_updates_per_s(seconds: float, transitions: int, settings: LearnerSettings) -> tuple[float, float]:
    """(updates per wall second, updates per CPU second of router + replay + learner)."""
    router = free_endpoint()
    run = f"bench-learner-{int(time.time())}"
    with tempfile.TemporaryDirectory() as runs:
        common = ["--router", router, "--run", run]
        procs = [spawn("router", "--listen", router, "--auth", "off"),
                 # Rate limiting off: with no actor inserting, the ratio would soon stop the learner.
                 spawn("replay", *common, "--min-size", str(transitions // 2), "--runs-dir", runs,
                       "--samples-per-insert", "0", "--snapshot-interval-s", "0")]
        try:
            fill_replay(router, run, transitions)
            service = dataclasses.replace(settings, router=router, run=run, runs_dir=runs,
                                          log_interval_s=seconds / 3, checkpoint_every=10**9,
                                          checkpoint_interval_s=0)
            procs.append(spawn("learner", *to_flags(service)))
            metrics = Path(runs) / run / "metrics.jsonl"
            deadline = time.monotonic() + seconds * 3 + 60
            seen: list[tuple[int, float]] = []  # (updates, CPU seconds of the three services) per row
            rates: list[float] = []
            while time.monotonic() < deadline and len(rates) < 4:
                time.sleep(0.05)
                rows = [json.loads(x) for x in metrics.read_text().splitlines()] if metrics.exists() else []
                if len(rows) > len(seen):
                    seen.append((rows[-1]["updates"], sum(cpu_s(p.pid) for p in procs)))
                    # Skip windows before training started (and the first, partial one).
                    rates = [r["updates_per_s"] for r in rows if r["updates"] > 0][1:]
        finally:
            stop(*reversed(procs))
    span = [x for x in seen if x[0] > 0][-4:]
    per_cpu = (span[-1][0] - span[0][0]) / (span[-1][1] - span[0][1]) if len(span) > 1 else 0.0
    return (median(rates[:3]) if rates else 0.0), per_cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench learner", description=__doc__)
    parser.add_argument("--rounds", type=int, default=3, help="plain/service pairs (default 3)")
    parser.add_argument("--seconds", type=float, default=15.0, help="measured seconds per run")
    parser.add_argument("--transitions", type=int, default=5000, help="transitions in the replay")
    parser.add_argument("--batch", type=int, default=16, help="batch size (the paper: 16)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in both loops")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                        help="where both loops train (auto: a GPU where present)")
    a = parser.parse_args(argv)
    tune_heap()  # the in-process loops run with the services' heap settings
    settings = LearnerSettings(batch_size=a.batch, torch_threads=a.threads,
                               device=resolve_device(a.device))
    plain, service, plain_cpu, service_cpu = [], [], [], []
    for i in range(a.rounds):
        wall, cpu = plain_updates_per_s(a.seconds, a.transitions, settings)
        plain.append(wall)
        plain_cpu.append(cpu)
        wall, cpu = service_updates_per_s(a.seconds, a.transitions, settings)
        service.append(wall)
        service_cpu.append(cpu)
        print(f"round {i + 1}: plain {plain[-1]:.1f} updates/s ({plain_cpu[-1]:.1f} per CPU s), "
              f"service {service[-1]:.1f} updates/s ({service_cpu[-1]:.1f} per CPU s)", flush=True)
    ratios = [s / p for s, p in zip(service, plain) if p > 0]
    cpu_ratios = [s / p for s, p in zip(service_cpu, plain_cpu) if p > 0]
    emit({"bench": "learner", "batch": a.batch, "threads": a.threads, "device": settings.device,
          "plain_updates_per_s": median(plain), "service_updates_per_s": median(service),
          "service_samples_per_s": round(median(service) * a.batch, 1),
          "ratio_median": round(float(np.median(ratios)), 3) if ratios else None,
          "plain_updates_per_cpu_s": median(plain_cpu),
          "service_updates_per_cpu_s": median(service_cpu),
          "cpu_ratio_median": round(float(np.median(cpu_ratios)), 3) if cpu_ratios else None,
          "rounds": {"plain": [round(x, 2) for x in plain], "service": service,
                     "plain_per_cpu_s": [round(x, 2) for x in plain_cpu],
                     "service_per_cpu_s": [round(x, 2) for x in service_cpu]}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
