"""``dino bench fleet``: a fleet of actors on hosts behind shaped links, against a central
host's router, sharded replay and learner, on this one machine.

Each host is a network namespace joined to the central one by a veth pair shaped to
``--link`` each way (``tc ... tbf``; netem is not in this kernel). Each host has its own
router (``dino router --connect``), linked to the central router, and ``--actors-per-host``
actors of ``bench.fleet_actor``: the actor service's own code on the recorded game frames
at ``--rate`` steps/s each, acting at random. One real browser actor (``dino actor``) joins
host 1. The central host runs the router, ``--shards`` replay shards (no rate limiter: the
fleet inserts as fast as it plays, and the bench measures what the replay takes) and the
learner, which trains throughout.

After a warm-up, over ``--seconds`` it measures, from counters:
- the transitions stored per second, and the learner's updates per second;
- bytes per transition up each host's link (its veth counter over its actors' steps);
- weights copies per host link per broadcast (bytes down the link over broadcasts x the
  weights payload's size);
- CPU per 1,000 transitions stored: the replay shards', the central router's, the host
  routers';
- the fleet's policy lag (the learner's log rows: median and max).
Then the actors stop (each publishes its tail and waits for its acknowledgements), and the
run's counters give transitions offered (the actors' steps) against stored, and every loss
counted. The final line is JSON.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from proto.messages import encode
from proto.network import QNetwork, to_weights

from .common import cpu_s, emit, wait_for
from .metrics_spans import MetricsTail
from .netns import Procs, Star

RUN = "fleet"
LOG_INTERVAL_S = 5.0
LOCAL = "tcp/127.0.0.1:7447"


def _dino(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "cli", *args], check=True, capture_output=True, text=True)


class Fleet:
    """The namespaces, the secrets and every process of one fleet run."""

    def __init__(self, hosts: int, per_host: int, shards: int, rate: float, link: str,
                 browser: bool, work: Path) -> None:
        self.hosts, self.per_host, self.shards = hosts, per_host, shards
        self.rate, self.browser, self.work = rate, browser, work
        self.star = Star(hosts, rate=link)
        self.secrets = work / RUN / "secrets"
        self.rows = MetricsTail(work / RUN / "metrics.jsonl")
        (work / "logs").mkdir(parents=True, exist_ok=True)
        self.procs = Procs(work / "logs")
        self.ids = {h: [f"h{h}-{j}" for j in range(per_host)] for h in range(1, hosts + 1)}

    def __enter__(self) -> "Fleet":
        self.star.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.procs.stop()
        finally:
            self.star.__exit__(*exc)

    def start(self) -> None:
        runs = str(self.work)
        _dino("secrets", "--run", RUN, "--runs-dir", runs)
        for h, ids in self.ids.items():
            extra = ["browser-0"] if self.browser and h == 1 else []
            _dino("secrets", "--run", RUN, "--runs-dir", runs, "--host", f"host{h}",
                  *[a for i in ids + extra for a in ("--actor", i)])
        central = self.star.central
        # Every service sends over TCP (--shm-mb 0): the namespaces share /dev/shm, and a
        # shared-memory reference crossing a host's link would stand for the bytes.
        self.procs.start("router", central, "-m", "cli", "router", "--listen", "tcp/0.0.0.0:7447",
                         "--run", RUN, "--users", str(self.secrets / "users"))
        for i in range(self.shards):
            self.procs.start(f"replay-{i}", central, "-m", "cli", "replay", "--router", LOCAL,
                             "--run", RUN, "--runs-dir", runs, "--shard", str(i), "--shards",
                             str(self.shards), "--credentials", str(self.secrets / "replay"),
                             "--samples-per-insert", "0", "--snapshot-interval-s", "0",
                             "--capacity", "100000", "--shm-mb", "0")
        self.procs.start("learner", central, "-m", "cli", "learner", "--router", LOCAL,
                         "--run", RUN, "--runs-dir", runs, "--replay-shards", str(self.shards),
                         "--credentials", str(self.secrets / "learner"), "--eval-interval-s", "0",
                         "--log-interval-s", str(LOG_INTERVAL_S), "--shm-mb", "0")
        for h, ids in self.ids.items():
            ns, place = self.star.hosts[h - 1], self.secrets / "hosts" / f"host{h}"
            self.procs.start(f"router-{h}", ns, "-m", "cli", "router", "--listen", LOCAL,
                             "--connect", f"tcp/{self.star.central_ip(h)}:7447", "--run", RUN,
                             "--users", str(place / "users"))
            self.procs.start(f"actors-{h}", ns, "-m", "bench.fleet_actor", "--router", LOCAL,
                             "--run", RUN, "--ids", ",".join(ids), "--credentials-dir", str(place),
                             "--rate", str(self.rate), "--replay-shards", str(self.shards))
            if self.browser and h == 1:
                self.procs.start("browser-actor", ns, "-m", "cli", "actor", "--router", LOCAL,
                                 "--run", RUN, "--id", "browser-0", "--replay-shards",
                                 str(self.shards), "--credentials", str(place / "actor.browser-0"))

    @property
    def actors(self) -> int:
        return self.hosts * self.per_host + int(self.browser)

    def pids(self, prefix: str) -> list[int]:
        return [p.pid for name, p in self.procs.procs if name.startswith(prefix) and p.poll() is None]

    def cpu(self, prefix: str) -> float:
        return sum(cpu_s(pid) for pid in self.pids(prefix))

    def counters(self) -> dict:
        """Every counter the figures are made of, as of now."""
        rows = self.rows()
        return {"time": time.monotonic(), "row": rows[-1] if rows else {},
                "up": [self.star.sent_up(h) for h in self.ids],
                "down": [self.star.sent_down(h) for h in self.ids],
                "cpu": {k: self.cpu(k) for k in ("replay-", "router", "router-", "actors-",
                                                  "learner")}}

    def dead(self) -> list[str]:
        return [name for name, p in self.procs.procs if p.poll() is not None]


def _figures(fleet: Fleet, a: dict, b: dict, rows: list[dict], weights_bytes: int) -> dict:
    seconds = b["time"] - a["time"]
    stored = b["row"]["transitions"] - a["row"]["transitions"]
    steps = b["row"]["env_steps"] - a["row"]["env_steps"]
    broadcasts = b["row"]["weights_version"] - a["row"]["weights_version"]
    up = [y - x for x, y in zip(a["up"], b["up"])]
    down = [y - x for x, y in zip(a["down"], b["down"])]
    per_actor = steps / fleet.actors  # every actor is held to the same pace
    on_host = [fleet.per_host + int(fleet.browser and h == 1) for h in fleet.ids]
    cpu = {k: b["cpu"][k] - a["cpu"][k] for k in a["cpu"]}
    central_router = cpu["router"] - cpu["router-"]  # "router" counts the host routers too
    lags = [r["policy_lag"] for r in rows if r.get("policy_lag") is not None]
    per_1000 = 1000 / stored if stored else float("nan")
    return {
        "window_s": round(seconds, 1),
        "stored_per_s": round(stored / seconds, 1),
        "env_steps_per_s": round(steps / seconds, 1),
        "updates_per_s": round((b["row"]["updates"] - a["row"]["updates"]) / seconds, 2),
        "bytes_per_transition_up": [round(u / (per_actor * n + 1e-9), 1)
                                    for u, n in zip(up, on_host)],
        "weights_broadcasts": broadcasts,
        "weights_bytes": weights_bytes,
        "weights_copies_per_link_per_broadcast": [round(d / (broadcasts * weights_bytes), 3)
                                                  if broadcasts else None for d in down],
        "replay_cpu_s_per_1000": round(cpu["replay-"] * per_1000, 4),
        "central_router_cpu_s_per_1000": round(central_router * per_1000, 4),
        "host_routers_cpu_s_per_1000": round(cpu["router-"] * per_1000, 4),
        "fleet_actors_cpu_s_per_1000": round(cpu["actors-"] * per_1000, 4),
        "learner_cpu_share": round(cpu["learner"] / seconds, 3),
        "policy_lag_median": float(np.median(lags)) if lags else None,
        "policy_lag_max": max(lags) if lags else None,
    }


def _accounting(row: dict) -> dict:
    """Transitions offered (the actors' steps) against stored, and every loss counted."""
    offered, stored = row["env_steps"], row["transitions"]
    counted = row.get("actor_unsent_lost_steps", 0) + row["replay_lost_transitions"]
    return {"offered": offered, "stored": stored, "counted_lost": counted,
            "uncounted_lost": offered - stored - counted,
            "chunks_lost": row["replay_lost_chunks"],
            "chunks_duplicated": row["replay_duplicated_chunks"],
            "chunks_resent": row.get("replay_resent_chunks", 0)}


def run_fleet(hosts: int, per_host: int, seconds: float, rate: float, shards: int, link: str,
              browser: bool, warmup_s: float = 20.0, work: Path | None = None) -> dict:
    work = work or Path(tempfile.mkdtemp(prefix="dino-fleet-"))
    weights_bytes = len(encode(to_weights(QNetwork(3, dueling=True), 1)))
    with Fleet(hosts, per_host, shards, rate, link, browser, work) as fleet:
        fleet.start()
        # Warm: every actor heard, and the learner training.
        ready = wait_for(lambda: (r := (fleet.rows() or [{}])[-1]).get("actors_alive") ==
                      fleet.actors and r.get("updates", 0) > 0 and r, 180)
        if not ready:
            raise RuntimeError(f"the fleet never came up (dead: {fleet.dead()}); logs in "
                               f"{work / 'logs'}")
        time.sleep(warmup_s)
        a = fleet.counters()
        time.sleep(seconds)
        b = fleet.counters()
        rows = [r for r in fleet.rows() if r["time"] >= time.time() - seconds]
        figures = _figures(fleet, a, b, rows, weights_bytes)
        shaped = fleet.star.shaped(1)
        # The actors stop, their tails published and acknowledged; then the counters settle.
        fleet.procs.stop(*[n for n, _ in fleet.procs.procs if n.startswith(("actors-", "browser"))])
        time.sleep(3 * LOG_INTERVAL_S)
        final = fleet.rows()[-1]
        dead = [n for n in fleet.dead() if not n.startswith(("actors-", "browser"))]
    return {"hosts": hosts, "actors_per_host": per_host, "browser_actor": browser,
            "actors": hosts * per_host + int(browser), "shards": shards, "rate": rate,
            "link": link, "link_qdisc": shaped, "seconds": seconds, **figures,
            **_accounting(final), "services_died": dead,
            "replay_shards": final.get("replay_shards"), "work": str(work)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench fleet", description=__doc__.splitlines()[0])
    parser.add_argument("--hosts", type=int, default=8)
    parser.add_argument("--actors-per-host", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--rate", type=float, default=450.0, help="steps/s of each actor")
    parser.add_argument("--shards", type=int, default=2)
    parser.add_argument("--link", default="1gbit", help="each host link's rate, as tc takes it")
    parser.add_argument("--no-browser", action="store_true", help="leave the browser actor out")
    args = parser.parse_args(argv)
    result = run_fleet(args.hosts, args.actors_per_host, args.seconds, args.rate, args.shards,
                       args.link, not args.no_browser)
    emit(result)
    return 0 if result["uncounted_lost"] == 0 and not result["services_died"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
