"""10,000 hostile payloads to each live service: none crashes, every one is counted."""
import json
import signal
import time

import zenoh

from conftest import dino, wait_for
from hostile import hostile_payloads, sample_payload
from proto import messages as m
from proto.keys import Keys
from proto.transport import open_client

PER_SERVICE = 10_000


def _rejected_by_decoder(kind, count: int, seed: int) -> list[bytes]:
    """Hostile payloads that the decoder itself refuses (a random mutation can stay valid)."""
    out = []
    for payload in hostile_payloads(sample_payload(kind), kind, count, seed):
        try:
            m.decode(payload, kind)
        except m.WireError:
            out.append(payload)
    return out


def _last_row(path):
    lines = path.read_text().splitlines() if path.exists() else []
    return json.loads(lines[-1]) if lines else None


def test_live_services_survive_and_count_hostile_payloads(tmp_path, router_endpoint):
    run = "fuzz"
    keys = Keys(run)
    common = ["--router", router_endpoint, "--run", run]
    metrics = tmp_path / run / "metrics.jsonl"
    procs = [dino("router", "--listen", router_endpoint),
             dino("replay", *common, "--min-size", "200", "--runs-dir", str(tmp_path),
                  "--snapshot-interval-s", "0"),
             dino("learner", *common, "--runs-dir", str(tmp_path), "--log-interval-s", "1"),
             dino("actor", *common, "--id", "fuzz-0")]
    try:
        assert wait_for(lambda: (_last_row(metrics) or {}).get("env_steps", 0) > 0, 90)
        # Each service's share, split over the keys and queryables it serves.
        plan = {
            "replay": [("put", keys.transitions("fuzz-x"), m.TransitionChunk, 4000),
                       ("put", keys.priorities, m.PriorityUpdate, 2000),
                       ("get", keys.sample, m.SampleRequest, 2000),
                       ("get", keys.credit, m.CreditRequest, 2000)],
            "learner": [("put", keys.episodes("fuzz-x"), m.Episode, 4000),
                        ("put", keys.actor_status("fuzz-x"), m.ActorStatus, 4000),
                        ("put", keys.replay_stats, m.ReplayStats, 2000)],
            "actor": [("put", keys.weights, m.Weights, 5000),
                      ("put", keys.progress, m.Progress, 5000)],
        }
        sent = dict.fromkeys(plan, 0)
        with open_client(router_endpoint) as session:
            for service, targets in plan.items():
                assert sum(t[3] for t in targets) == PER_SERVICE
                for i, (how, key, kind, count) in enumerate(targets):
                    payloads = _rejected_by_decoder(kind, count, seed=i)
                    sent[service] += len(payloads)
                    if how == "put":
                        pub = session.declare_publisher(
                            key, congestion_control=zenoh.CongestionControl.BLOCK,
                            reliability=zenoh.Reliability.RELIABLE)
                        for p in payloads:
                            pub.put(p)
                        pub.undeclare()
                    else:
                        for p in payloads:
                            replies = list(session.get(key, payload=p, timeout=5))
                            assert replies and all(r.err is not None for r in replies)
            # Counted while the session is open: closing it would drop what its
            # transmission queue still holds (BLOCK only waits for room in that queue).
            before = _last_row(metrics)["env_steps"]

            def counted():
                row = _last_row(metrics)
                ok = (sum(row["replay_rejected"].values()) == sent["replay"]
                      and sum(row["rejected"].values()) == sent["learner"]
                      and sum(row["actors_rejected"].values()) == sent["actor"]
                      and row["env_steps"] > before)
                return row if ok else None

            row = wait_for(counted, 60)
            last = _last_row(metrics)
            assert row, (sent, {k: last[k] for k in ("replay_rejected", "rejected", "actors_rejected",
                                                     "env_steps", "actors_alive")}, before)
        assert all(p.poll() is None for p in procs), "a service died"
        assert row["actors_alive"] == 1 and row["replay_size"] > 0
        assert sent["replay"] > 0.9 * PER_SERVICE and sent["learner"] > 0.9 * PER_SERVICE
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.communicate(timeout=20)
            except Exception:
                p.kill()
                p.communicate()
