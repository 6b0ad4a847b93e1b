"""Ten oversize payloads cost the router and the services no lasting memory."""
import json
import signal
import time

import psutil
import pytest

from conftest import dino, wait_for
from proto.keys import Keys
from proto.transport import open_client

pytestmark = pytest.mark.slow
SMALLEST = 40 * 2**20  # the smaller of the two oversize payloads


def _rss(procs: dict) -> dict:
    return {name: p.memory_info().rss for name, p in procs.items()}


def test_oversize_payloads_leave_no_lasting_memory(tmp_path, router_endpoint):
    keys = Keys("big")
    metrics = tmp_path / "big" / "metrics.jsonl"
    up = dino("up", "--run", "big", "--router", router_endpoint, "--runs-dir", str(tmp_path),
              "--preset", "paper", "--capacity", "2000", "--min-size", "300", "--log-interval-s", "2",
              "--auth", "off")  # a router open to anyone: the worst case for memory
    try:
        def rows():
            text = metrics.read_text() if metrics.exists() else ""
            return [json.loads(x) for x in text.splitlines() if x.strip()]
        # Warm: the replay full (about 2,000 transitions), the learner training.
        assert wait_for(lambda: any(r["replay_size"] >= 1900 and r["updates"] > 200 for r in rows()), 150, 1)
        time.sleep(10)
        procs = {name: next(p for p in psutil.Process(up.pid).children()
                            if f"cli {name}" in " ".join(p.cmdline()))
                 for name in ("router", "replay", "learner", "actor")}
        before = _rss(procs)
        attacked = (keys.weights, keys.transitions("big-x"))
        with open_client(router_endpoint) as session:
            for i in range(10):
                # Half beyond what any link takes, half beyond what a weights message may be.
                size = 100 * 2**20 if i % 2 else SMALLEST
                for key in attacked:
                    session.put(key, b"\x00" * size)
                time.sleep(0.5)
            # The router drops the rest of a 40 MB message that it cannot queue, and the
            # receiver's Zenoh holds the part it got until the next message in pieces on that
            # channel begins (up to 37 MB, measured). The learner's weights between hosts are
            # such messages; here, one invalid 2 MB message on each key, with the same QoS.
            for key in attacked:
                session.put(key, b"\x01" * (2 << 20))
        time.sleep(15)  # the services hand freed memory back every few seconds
        after = _rss(procs)
        grown = {n: round(after[n] / before[n], 3) for n in procs}
        print("RSS after / before:", grown, {n: before[n] >> 20 for n in procs})
        # One payload kept would add 40 MB or more. Allow half of that (a small process's buffer
        # pools move by a few MB under load) or 10 % of a large one's own churn (the learner).
        kept = {n: after[n] - before[n] for n in procs}
        assert all(kept[n] < SMALLEST // 2 or grown[n] <= 1.10 for n in procs), (grown, kept)
        assert up.poll() is None, "dino up stopped"
    finally:
        up.send_signal(signal.SIGTERM)
        up.communicate(timeout=30)
