"""``dino bench learner-fleet``: the central host's side (router, replay shards, the learner on
``--device``) against fleets of browserless actors (``bench.fleet_actor``) on this same
machine, one fleet size after another: the learner's updates/s at each, and which device
``--device auto`` picks. What ``scripts/gpu-fleet.sh`` runs on a GPU machine.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from .common import emit, free_endpoint, spawn, stop, wait_for
from .metrics_spans import MetricsTail

RUN = "learner-fleet"
PER_PROCESS = 8  # fleet actors per process, as on a fleet host
LOG_INTERVAL_S = 2.0


def measure(actors: int, seconds: float, device: str, shards: int, rate: float, work: Path) -> dict:
    """One fleet of ``actors``: updates/s, env steps/s and transitions stored/s over
    ``seconds`` once the learner trains with every actor heard."""
    router, run = free_endpoint(), f"{RUN}-{actors}"
    procs = [spawn("router", "--listen", router, "--auth", "off")]
    for i in range(shards):
        procs.append(spawn("replay", "--router", router, "--run", run, "--runs-dir", str(work),
                           "--shard", str(i), "--shards", str(shards), "--snapshot-interval-s",
                           "0", "--samples-per-insert", "0", "--capacity", "100000"))
    learner_log = (work / f"learner-{actors}.log").open("w")
    procs.append(spawn("learner", "--router", router, "--run", run, "--runs-dir", str(work),
                       "--replay-shards", str(shards), "--device", device, "--eval-interval-s",
                       "0", "--log-interval-s", str(LOG_INTERVAL_S), log=learner_log))
    for p in range(math.ceil(actors / PER_PROCESS)):
        ids = [f"a{p}-{j}" for j in range(min(PER_PROCESS, actors - p * PER_PROCESS))]
        procs.append(spawn("--router", router, "--run", run, "--ids", ",".join(ids),
                           "--rate", str(rate), "--replay-shards", str(shards),
                           module="bench.fleet_actor"))
    rows = MetricsTail(work / run / "metrics.jsonl")
    try:
        warm = wait_for(lambda: (r := (rows() or [{}])[-1]).get("actors_alive") == actors
                     and r.get("updates", 0) > 100 and r, 180)
        if not warm:
            raise RuntimeError(f"{actors} actors and the learner never trained together; "
                               f"see {learner_log.name}")
        start = warm
        time.sleep(seconds)
        end = rows()[-1]
    finally:
        stop(*reversed(procs))
        learner_log.close()
    span = end["time"] - start["time"]
    return {"actors": actors, "seconds": round(span, 1),
            "updates_per_s": round((end["updates"] - start["updates"]) / span, 2),
            "env_steps_per_s": round((end["env_steps"] - start["env_steps"]) / span, 1),
            "stored_per_s": round((end["transitions"] - start["transitions"]) / span, 1),
            "device": _device(Path(learner_log.name).read_text())}


def _device(log: str) -> str:
    """The device the learner says it trains on (its first line: "... on cuda ...")."""
    for line in log.splitlines():
        if "learner up" in line and " on " in line:
            return line.split(" on ", 1)[1].split(",")[0].strip()
    return "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench learner-fleet",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--actors", default="8,32,64", help="fleet sizes, comma-separated")
    parser.add_argument("--seconds", type=float, default=40.0, help="measured at each size")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--shards", type=int, default=2)
    parser.add_argument("--rate", type=float, default=450.0, help="steps/s of each actor")
    args = parser.parse_args(argv)
    import torch

    from learner.settings import resolve_device

    work = Path(tempfile.mkdtemp(prefix="dino-learner-fleet-"))
    runs = [measure(int(n), args.seconds, args.device, args.shards, args.rate, work)
            for n in args.actors.split(",")]
    emit({"device": args.device, "auto_picks": resolve_device("auto"),
          "cuda_available": torch.cuda.is_available(),
          "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
          "shards": args.shards, "rate": args.rate, "runs": runs})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
