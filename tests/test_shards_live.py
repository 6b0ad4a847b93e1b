"""A replay in two shards under `dino up`, for real: each actor's chunks reach its own shard,
the learner draws from both, and a shard that stops stalls only its own actor; killed, it
is restarted from its own files and counted, and its actor goes on."""
import json
import signal
import threading
import time

import psutil
import pytest

from conftest import credentials, dino, still_running, wait_for
from proto.keys import Keys
from proto.messages import ActorStatus, ReplayStats, decode
from proto.transport import open_client

pytestmark = pytest.mark.slow

RUN = "shards"


class Heard:
    """Each shard's newest stats and each actor's newest status, as the learner hears them."""

    def __init__(self, session) -> None:
        self.stats: dict[int, ReplayStats] = {}
        self.steps: dict[str, int] = {}
        every = Keys(RUN, None)
        session.declare_subscriber(every.replay_stats, self._on_stats)
        session.declare_subscriber(every.all_actor_status, self._on_status)

    def _on_stats(self, sample) -> None:
        self.stats[int(str(sample.key_expr).split("/")[-2])] = decode(sample.payload.to_bytes(),
                                                                       ReplayStats)

    def _on_status(self, sample) -> None:
        msg = decode(sample.payload.to_bytes(), ActorStatus)
        self.steps[msg.actor] = msg.env_steps


def _rows(path):
    text = path.read_text() if path.exists() else ""
    return [json.loads(x) for x in text.splitlines() if x.strip()]


def _shard_process(up, shard: int) -> psutil.Process:
    for p in still_running(psutil.Process(up.pid).children()):
        try:
            line = " ".join(p.cmdline())
        except psutil.Error:
            continue
        if "cli replay" in line and f"--shard {shard} " in line + " ":
            return p
    raise LookupError(shard)


def test_each_actor_feeds_its_shard_and_a_stopped_shard_stalls_only_its_own(tmp_path, router_endpoint):
    metrics = tmp_path / RUN / "metrics.jsonl"
    up = dino("up", "--run", RUN, "--router", router_endpoint, "--runs-dir", str(tmp_path),
              "--actors", "2", "--replay-shards", "2", "--min-size", "200",
              "--log-interval-s", "2", "--snapshot-interval-s", "30", "--eval-interval-s", "0")
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(up.stdout), daemon=True).start()
    try:
        def both_feed():
            rows = _rows(metrics)
            shards = rows[-1]["replay_shards"] if rows else {}
            return rows[-1] if (len(shards) == 2 and rows[-1]["updates"] > 50 and all(
                s["inserted"] > 300 and s["sampled"] > 0 for s in shards.values())) else None
        row = wait_for(both_feed, 180, 1)
        assert row, f"both shards fed and sampled: {_rows(metrics)[-1:]}"
        with open_client(router_endpoint, credentials=credentials(tmp_path, RUN, "learner")) as s:
            heard = Heard(s)
            assert wait_for(lambda: len(heard.stats) == 2 and len(heard.steps) == 2, 10, 0.2)
            assert set(heard.stats[0].actors) == {"actor-0"}
            assert set(heard.stats[1].actors) == {"actor-1"}

            # Shard 1 stops: no stats, no credit, no batches. Its actor stalls; actor-0, its
            # shard and the learner go on.
            stopped = _shard_process(up, 1)
            stopped.send_signal(signal.SIGSTOP)
            time.sleep(6)  # its actor's credit times out, and its last chunk is held
            before = (dict(heard.steps), heard.stats[0].inserted, _rows(metrics)[-1])
            time.sleep(8)
            after = (dict(heard.steps), heard.stats[0].inserted, _rows(metrics)[-1])
            assert after[0]["actor-0"] > before[0]["actor-0"] + 200, "actor-0 went on"
            assert after[0]["actor-1"] - before[0]["actor-1"] <= 64, "actor-1 stalled"
            assert after[1] > before[1] + 200, "shard 0 went on inserting"
            assert after[2]["updates"] > before[2]["updates"], "the learner went on training"
            assert after[2]["replay_shards"]["1"]["answering"] is False
            assert "1: size" in "".join(lines) and "(not answering)" in "".join(lines)

            # Killed, it is restarted from its own files; its actor goes on.
            stopped.send_signal(signal.SIGKILL)
            stopped.send_signal(signal.SIGCONT)
            resumed = wait_for(lambda: (r := _rows(metrics)[-1])["replay_restarts"] >= 1
                               and r["replay_shards"]["1"]["answering"] and r, 60, 1)
            assert resumed, "shard 1 back, its restart counted"
            steps = heard.steps["actor-1"]
            assert wait_for(lambda: heard.steps["actor-1"] > steps + 200, 60, 1), "actor-1 goes on"
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    out = "".join(lines)
    assert "replay shard 1 restarted" in out and "Traceback" not in out, out[-3000:]
    assert (tmp_path / RUN / "replay" / "1").is_dir() and (tmp_path / RUN / "replay" / "0").is_dir()
