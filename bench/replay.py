"""``dino bench replay``: the replay service over Zenoh, next to its storage in-process.

Inserts/s: chunks of 32 random frames published to ``dino replay`` as fast as the
publisher goes, counted by the replay's own ``inserted`` counter. Samples/s and batch
round trip: sequential ``get`` of batches through the router, once with the replay's
shared-memory pool (the default) and once over TCP (``--shm-mb 0``) in each round; CPU ms per
batch: what the replay, the router and this client spent (utime + stime) over those gets,
per batch. Resident MB: the replay process's VmRSS at 50,000 transitions, and after the
gets. The in-process Table gives the ceiling.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from proto.heap import tune_heap
from proto.keys import Keys
from proto.messages import Batch, ReplayStats, SampleRequest, decode, encode
from proto.transport import open_client, reliable_publisher
from replay.settings import ReplaySettings
from replay.table import Table

from .common import cpu_s, emit, free_endpoint, median, random_chunks, spawn, stop


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def in_process(transitions: int, batch: int, seconds: float) -> dict:
    ring = Table(transitions)
    chunks = list(random_chunks("p", 64))
    start, n, frames = time.perf_counter(), 0, 0
    # Until the ring is full (its size stays below its capacity: reset frames and the last
    # frames of a stack are no transitions) and a second has passed.
    while frames < transitions or time.perf_counter() - start < 1.0:
        c = chunks[n % len(chunks)]
        ring.add(c.actor, c.frames, c.first, c.actions, c.rewards, c.terminals, c.epsilons)
        n, frames = n + 1, frames + len(c)
    inserts = frames / (time.perf_counter() - start)
    rng = np.random.default_rng(0)
    start, k = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        encode(ring.sample(batch, rng))
        k += 1
    return {"inserts_per_s": inserts, "samples_per_s": k * batch / (time.perf_counter() - start)}


def service(transitions: int, batch: int, seconds: float, shm_mb: int) -> dict:
    router = free_endpoint()
    run = f"bench-replay-{int(time.time())}"
    keys = Keys(run)
    procs = [spawn("router", "--listen", router, "--auth", "off"),
             spawn("replay", "--router", router, "--run", run, "--capacity", str(transitions),
                   "--min-size", "100", "--samples-per-insert", "0", "--snapshot-interval-s", "0",
                   "--stats-interval-s", "0.2", "--shm-mb", str(shm_mb))]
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
            next(iter(querier.get(payload=request)))  # the first makes the pool, over TCP
            latencies = []
            cpu = [cpu_s(procs[1].pid), cpu_s(procs[0].pid), time.process_time()]
            start = time.perf_counter()
            while time.perf_counter() - start < seconds:
                t = time.perf_counter()
                reply = next(iter(querier.get(payload=request)))
                b = decode(reply.ok.payload, Batch)
                latencies.append(time.perf_counter() - t)
                assert len(b) == batch
            samples = len(latencies) * batch / (time.perf_counter() - start)
            cpu = [after - before for before, after in zip(cpu, [
                cpu_s(procs[1].pid), cpu_s(procs[0].pid), time.process_time()])]
            rss_after = _rss_mb(procs[1].pid)
    finally:
        stop(*reversed(procs))
    per_batch = [1e3 * c / len(latencies) for c in cpu]
    return {"inserts_per_s": inserts, "samples_per_s": samples, "resident_mb": rss,
            "resident_after_gets_mb": rss_after,
            "rtt_p50_ms": float(np.percentile(latencies, 50) * 1e3),
            "rtt_p99_ms": float(np.percentile(latencies, 99) * 1e3),
            "cpu_ms_per_batch": sum(per_batch), "replay_cpu_ms": per_batch[0],
            "router_cpu_ms": per_batch[1], "client_cpu_ms": per_batch[2],
            "size": stats[-1].size}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench replay", description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--transitions", type=int, default=50_000)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=5.0, help="seconds of sampling per round")
    a = parser.parse_args(argv)
    tune_heap()  # the in-process loops run with the services' heap settings
    runs = []
    for i in range(a.rounds):
        local = in_process(a.transitions, a.batch, a.seconds)
        shm = service(a.transitions, a.batch, a.seconds, shm_mb=ReplaySettings.shm_mb)
        tcp = service(a.transitions, a.batch, a.seconds, shm_mb=0)
        runs.append({"local": local, "shm": shm, "tcp": tcp})
        print(f"round {i + 1}: service {shm['inserts_per_s']:.0f} inserts/s, "
              f"{shm['samples_per_s']:.0f} samples/s, p50 {shm['rtt_p50_ms']:.2f} ms, "
              f"{shm['cpu_ms_per_batch']:.2f} CPU ms/batch (over TCP: {tcp['samples_per_s']:.0f} "
              f"samples/s, p50 {tcp['rtt_p50_ms']:.2f} ms, {tcp['cpu_ms_per_batch']:.2f} CPU "
              f"ms/batch), {shm['resident_mb']:.0f} MB; in-process "
              f"{local['inserts_per_s']:.0f} inserts/s, {local['samples_per_s']:.0f} samples/s",
              flush=True)
    pick = lambda side, key: median([r[side][key] for r in runs])  # noqa: E731
    ratio = lambda key: median([r["shm"][key] / r["tcp"][key] for r in runs])  # noqa: E731
    emit({"bench": "replay", "transitions": a.transitions, "batch": a.batch,
          "inserts_per_s": pick("shm", "inserts_per_s"),
          "samples_per_s": pick("shm", "samples_per_s"),
          "batch_rtt_p50_ms": pick("shm", "rtt_p50_ms"),
          "batch_rtt_p99_ms": pick("shm", "rtt_p99_ms"),
          **{key: pick("shm", key) for key in
             ("cpu_ms_per_batch", "replay_cpu_ms", "router_cpu_ms", "client_cpu_ms")},
          "resident_mb": pick("shm", "resident_mb"),
          "resident_after_gets_mb": pick("shm", "resident_after_gets_mb"),
          "stored": runs[-1]["shm"]["size"],
          "tcp_samples_per_s": pick("tcp", "samples_per_s"),
          "tcp_batch_rtt_p50_ms": pick("tcp", "rtt_p50_ms"),
          "tcp_cpu_ms_per_batch": pick("tcp", "cpu_ms_per_batch"),
          "tcp_resident_after_gets_mb": pick("tcp", "resident_after_gets_mb"),
          "shm_over_tcp_samples_per_s": ratio("samples_per_s"),
          "shm_over_tcp_cpu_ms_per_batch": ratio("cpu_ms_per_batch"),
          "in_process_inserts_per_s": pick("local", "inserts_per_s"),
          "in_process_samples_per_s": pick("local", "samples_per_s")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
