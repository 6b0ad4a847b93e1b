"""SIGSTOP of one process for 30 s: an actor holds up no other; the replay holds the actors
and the learner, who carry on once it goes on."""
import json
import signal
import time

import psutil
import pytest

from conftest import credentials, dino, wait_for
from proto.keys import Keys
from proto.messages import ActorStatus, decode
from proto.transport import open_client

pytestmark = pytest.mark.slow

HELD_AFTER_S = 8  # the stopped replay holds everyone within this


def _service(up, name: str) -> psutil.Process:
    return next(p for p in psutil.Process(up.pid).children() if name in " ".join(p.cmdline()))


def test_a_stopped_actor_holds_up_no_one(tmp_path, router_endpoint):
    """Actor 0 stopped for 30 s: actor 1 keeps stepping, the learner keeps training."""
    keys = Keys("stall")
    metrics = tmp_path / "stall" / "metrics.jsonl"
    up = dino("up", "--run", "stall", "--router", router_endpoint, "--runs-dir", str(tmp_path),
              "--preset", "paper", "--actors", "2", "--min-size", "300", "--log-interval-s", "1",
              "--samples-per-insert", "0")
    progress: dict[str, list[tuple[float, int]]] = {"actor-0": [], "actor-1": []}
    try:
        assert wait_for(lambda: metrics.exists() and any(
            json.loads(x)["updates"] > 100 for x in metrics.read_text().splitlines()), 150, 1)
        with open_client(router_endpoint, credentials=credentials(tmp_path, "stall", "learner")) as session:
            def on_status(sample):
                msg = decode(sample.payload.to_bytes(), ActorStatus)
                progress[msg.actor].append((time.monotonic(), msg.env_steps))
            session.declare_subscriber(keys.all_actor_status, on_status)
            time.sleep(3)
            stopped = _service(up, "--id actor-0")
            stopped.send_signal(signal.SIGSTOP)
            t0 = time.monotonic()
            time.sleep(30)
            stopped.send_signal(signal.SIGCONT)
            time.sleep(3)
        stalled = [t for t, _ in progress["actor-0"] if t0 + 1.5 < t < t0 + 30]
        assert progress["actor-0"] and not stalled, f"actor-0 went on during its stop: {stalled}"
        # Actor 1's status arrived every second throughout, its steps growing: its longest
        # silence or standstill is what the stopped actor cost it.
        beats = [(t, s) for t, s in progress["actor-1"] if t0 - 2 < t < t0 + 32]
        gaps = [b[0] - a[0] for a, b in zip(beats, beats[1:])]
        still = [b[0] - a[0] for a, b in zip(beats, beats[1:]) if b[1] <= a[1]]
        assert beats and max(gaps) < 3.0, f"actor-1 fell silent: {max(gaps, default=None)}"
        assert not still, f"actor-1 stood still for {still}"
        rows = [json.loads(x) for x in metrics.read_text().splitlines()]
        during = [r for r in rows if not r["partial"] and r["time"] > time.time() - 33]
        assert during and all(r["updates_per_s"] > 0 for r in during[:-3]), \
            [r["updates_per_s"] for r in during]
    finally:
        up.send_signal(signal.SIGTERM)
        up.communicate(timeout=30)


def test_a_stopped_replay_holds_everyone_then_they_carry_on(tmp_path, router_endpoint):
    metrics = tmp_path / "stall2" / "metrics.jsonl"
    up = dino("up", "--run", "stall2", "--router", router_endpoint, "--runs-dir", str(tmp_path),
              "--preset", "paper", "--min-size", "300", "--log-interval-s", "1")

    def rows():
        return [json.loads(x) for x in metrics.read_text().splitlines()] if metrics.exists() else []
    try:
        assert wait_for(lambda: any(r["updates"] > 100 for r in rows()), 150, 1)
        replay = _service(up, "cli replay")
        replay.send_signal(signal.SIGSTOP)
        stopped = time.time()
        time.sleep(30)
        held = rows()[-1]
        replay.send_signal(signal.SIGCONT)
        resumed_at = time.monotonic()
        # Once the chunk in hand and the batches prefetched are used up (a few seconds),
        # the actor waits on its insert credit and the learner's loop waits for batches:
        # no step, no update.
        during = [r for r in rows() if stopped + HELD_AFTER_S < r["time"] < stopped + 30]
        assert len(during) >= 10, f"{len(during)} rows during the stop"
        first, last = during[0], during[-1]
        span = last["time"] - first["time"]
        assert last["env_steps"] == first["env_steps"], "the actor stepped on"
        assert last["updates"] == first["updates"], "the learner trained on"
        assert last["actors_waited_s"] - first["actors_waited_s"] >= span - 2, \
            f"the actor waited {last['actors_waited_s'] - first['actors_waited_s']} s of {span:.1f}"
        waits = [r["batch_wait_fraction"] for r in during[1:]]
        assert all(w > 0.9 for w in waits), f"the learner's loop did not wait: {waits}"
        assert wait_for(lambda: [r for r in rows() if r["updates"] > held["updates"] + 20
                                 and r["transitions"] > held["transitions"] + 200], 30, 0.5), \
            "training did not carry on after the replay came back"
        print(f"carried on {time.monotonic() - resumed_at:.1f} s after SIGCONT")
        assert up.poll() is None
    finally:
        up.send_signal(signal.SIGTERM)
        up.communicate(timeout=30)
