"""``dino bench optimizer``: the CPU one gradient step takes with each of Adam's kernels:
torch's loop over the parameters one at a time (its default on the CPU), ``foreach`` and
``fused`` (what the learner uses), for the learner's default network and the paper's.

One process, one torch thread, the same batches for every kernel (sampled from a Table of
random frames); rounds of ``--seconds`` per kernel, interleaved so that a slow minute of
the machine falls on all of them. CPU ms per step is this thread's CPU time per step.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from cli.presets import PRESETS
from learner.settings import LearnerSettings
from learner.trainer import Trainer
from proto.heap import tune_heap

from .common import emit, median, random_table

KERNELS = {"for-loop": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}
LEARNER_FIELDS = {f.name for f in dataclasses.fields(LearnerSettings)}
NETWORKS = {"default": LearnerSettings(device="cpu"),
            "paper": LearnerSettings(device="cpu", **{k: v for k, v in PRESETS["paper"].items()
                                                      if k in LEARNER_FIELDS})}


def cpu_ms_per_step(settings: LearnerSettings, rounds: int, seconds: float) -> dict[str, list[float]]:
    table = random_table(6000, 6000 // 32)
    rng = np.random.default_rng(0)
    batches = [table.sample(settings.batch_size, rng, settings.n_step) for _ in range(50)]
    trainers = {}
    for kernel, options in KERNELS.items():
        trainer = Trainer(settings)
        trainer.optimizer = torch.optim.Adam(trainer.online.parameters(), lr=settings.lr, **options)
        for b in batches[:5]:  # warm-up
            trainer.step(b)
        trainers[kernel] = trainer
    out: dict[str, list[float]] = {k: [] for k in KERNELS}
    for _ in range(rounds):
        for kernel, trainer in trainers.items():
            start, cpu, n = time.perf_counter(), time.thread_time(), 0
            while time.perf_counter() - start < seconds:
                trainer.step(batches[n % len(batches)])
                n += 1
            out[kernel].append(round((time.thread_time() - cpu) / n * 1e3, 2))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench optimizer", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5, help="rounds per kernel")
    parser.add_argument("--seconds", type=float, default=5.0, help="seconds per kernel and round")
    a = parser.parse_args(argv)
    tune_heap()  # the in-process loops run with the services' heap settings
    torch.set_num_threads(1)
    figures = {}
    for name, settings in NETWORKS.items():
        rounds = cpu_ms_per_step(settings, a.rounds, a.seconds)
        figures[name] = {"cpu_ms_per_step": {k: median(v) for k, v in rounds.items()},
                         "rounds": rounds,
                         "fused_over_for_loop": round(median(rounds["fused"])
                                                      / median(rounds["for-loop"]), 3)}
        print(f"{name} network: " + ", ".join(f"{k} {median(v):.2f} ms {v}"
                                              for k, v in rounds.items()), flush=True)
    emit({"bench": "optimizer", "unit": "CPU ms per gradient step, one torch thread",
          "torch": torch.__version__, **figures})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
