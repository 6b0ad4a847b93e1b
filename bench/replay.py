"""``dino bench replay``: the replay service over Zenoh, next to its storage in-process.

Inserts/s: chunks of 32 random frames published to ``dino replay`` as fast as the
publisher goes, counted by the replay's own ``inserted`` counter. Samples/s and batch
round trip: sequential ``get`` of batches through the router. Resident MB: the replay
process's VmRSS at 50,000 transitions. The in-process Table gives the ceiling.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from proto.keys import Keys
from proto.messages import Batch, ReplayStats, SampleRequest, decode, encode
from proto.transport import open_client, reliable_publisher
from replay.table import Table

from .common import emit, free_endpoint, median, random_chunks, spawn, stop


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def in_process(transitions: int, batch: int, seconds: float) -> dict:
    ring = Table(transitions)
    chunks = list(random_chunks("p", 64))
    start, n = time.perf_counter(), 0
    while ring.size < transitions or time.perf_counter() - start < 1.0:
        c = chunks[n % len(chunks)]
        ring.add(c.actor, c.frames, c.first, c.actions, c.rewards, c.terminals, c.epsilons)
        n += 1
    inserts = n * 32 / (time.perf_counter() - start)
    rng = np.random.default_rng(0)
    start, k = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        encode(ring.sample(batch, rng))
        k += 1
    return {"inserts_per_s": inserts, "samples_per_s": k * batch / (time.perf_counter() - start)}


def service(transitions: int, batch: int, seconds: float) -> dict:
    router = free_endpoint()
    run = f"bench-replay-{int(time.time())}"
    keys = Keys(run)
    procs = [spawn("router", "--listen", router, "--auth", "off"),
             spawn("replay", "--router", router, "--run", run, "--capacity", str(transitions),
                   "--min-size", "100", "--samples-per-insert", "0", "--snapshot-interval-s", "0",
                   "--stats-interval-s", "0.2")]
    try:
        with open_client(router) as session:
            stats: list[ReplayStats] = []
            session.declare_subscriber(keys.replay_stats,
                                       lambda s: stats.append(decode(s.payload.to_bytes(), ReplayStats)))
            pub = reliable_publisher(session, keys.transitions("bench-0"))
            while not pub.matching_status.matching or not stats:
                time.sleep(0.05)
            start = time.perf_counter()
            sent = 0
            for chunk in random_chunks("bench-0", (transitions * 11 // 10) // 32):
                pub.put(encode(chunk))
                sent += len(chunk)
            # Reset frames are not transitions: ~97% of the steps sent become transitions.
            while stats[-1].inserted < sent * 0.95 and time.perf_counter() - start < 120:
                time.sleep(0.05)
            inserts = stats[-1].inserted / (time.perf_counter() - start)
            time.sleep(2.0)  # steady state: the replay returns freed buffers once a second
            rss = _rss_mb(procs[1].pid)
            querier = session.declare_querier(keys.sample, timeout=5.0)
            request = encode(SampleRequest(batch))
            latencies = []
            start = time.perf_counter()
            while time.perf_counter() - start < seconds:
                t = time.perf_counter()
                reply = next(iter(querier.get(payload=request)))
                b = decode(reply.ok.payload.to_bytes(), Batch)
                latencies.append(time.perf_counter() - t)
                assert len(b) == batch
            samples = len(latencies) * batch / (time.perf_counter() - start)
    finally:
        stop(*reversed(procs))
    return {"inserts_per_s": inserts, "samples_per_s": samples, "resident_mb": rss,
            "rtt_p50_ms": float(np.percentile(latencies, 50) * 1e3),
            "rtt_p99_ms": float(np.percentile(latencies, 99) * 1e3),
            "size": stats[-1].size}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench replay", description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--transitions", type=int, default=50_000)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=5.0, help="seconds of sampling per round")
    a = parser.parse_args(argv)
    runs = []
    for i in range(a.rounds):
        local = in_process(a.transitions, a.batch, a.seconds)
        remote = service(a.transitions, a.batch, a.seconds)
        runs.append((local, remote))
        print(f"round {i + 1}: service {remote['inserts_per_s']:.0f} inserts/s, "
              f"{remote['samples_per_s']:.0f} samples/s, p50 {remote['rtt_p50_ms']:.2f} ms, "
              f"p99 {remote['rtt_p99_ms']:.2f} ms, {remote['resident_mb']:.0f} MB; in-process "
              f"{local['inserts_per_s']:.0f} inserts/s, {local['samples_per_s']:.0f} samples/s",
              flush=True)
    pick = lambda side, key: median([r[side][key] for r in runs])  # noqa: E731
    emit({"bench": "replay", "transitions": a.transitions, "batch": a.batch,
          "inserts_per_s": pick(1, "inserts_per_s"), "samples_per_s": pick(1, "samples_per_s"),
          "batch_rtt_p50_ms": pick(1, "rtt_p50_ms"), "batch_rtt_p99_ms": pick(1, "rtt_p99_ms"),
          "resident_mb": pick(1, "resident_mb"), "stored": runs[-1][1]["size"],
          "in_process_inserts_per_s": pick(0, "inserts_per_s"),
          "in_process_samples_per_s": pick(0, "samples_per_s")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
