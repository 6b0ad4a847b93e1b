"""Two hosts without containers: router, replay and learner in one network namespace, two
actors in another, joined by a veth pair. Transitions must cross the link to the replay and
trained weights must cross it back to both actors; with the link down for 10 s, the run
resumes by itself."""
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from conftest import ROOT, wait_for
from bench.netns import Procs, Star, ip

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
    pytest.mark.skipif(shutil.which("ip") is None, reason="needs iproute2's ip"),
]

RUN = "netns"

# Runs in namespace A beside the replay: writes the replay's newest stats to a file.
STATS_WATCHER = r"""
import json, os, signal, sys, threading
from proto.keys import Keys
from proto.messages import ReplayStats, decode
from proto.transport import open_client
run, router, out, credentials = sys.argv[1:5]
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
def on_stats(sample):
    msg = decode(sample.payload.to_bytes(), ReplayStats)
    with open(out + ".part", "w") as f:
        json.dump({"inserted": msg.inserted, "actors": msg.actors}, f)
    os.replace(out + ".part", out)
with open_client(router, credentials=credentials) as session:
    session.declare_subscriber(Keys(run).replay_stats, on_stats)
    stop.wait(600)
"""


def _rows(path):
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_actors_in_another_namespace_feed_the_replay_and_get_trained_weights(tmp_path):
    router = f"tcp/{Star.central_ip(1)}:7447"
    common = ("--router", router, "--run", RUN)
    # As the README's several machines: credentials made on host A, an actor's handed to B.
    secrets = tmp_path / "runs" / RUN / "secrets"
    subprocess.run([sys.executable, "-m", "cli", "secrets", "--runs-dir", str(tmp_path / "runs"),
                    "--run", RUN, "--actor", "b-0", "--actor", "b-1"], check=True, cwd=ROOT)
    metrics = tmp_path / "runs" / RUN / "metrics.jsonl"
    stats = tmp_path / "replay-stats.json"
    procs = Procs(tmp_path)
    with Star(1) as hosts:
        a, (b,), (_, vb) = hosts.central, hosts.hosts, hosts.devices(1)
        try:
            procs.start("router", a, "-m", "cli", "router", "--listen", router, "--run", RUN,
                        "--users", str(secrets / "users"))
            procs.start("replay", a, "-m", "cli", "replay", *common, "--min-size", "300",
                        "--credentials", str(secrets / "replay"))
            procs.start("learner", a, "-m", "cli", "learner", *common,
                        "--runs-dir", str(tmp_path / "runs"), "--log-interval-s", "2",
                        "--credentials", str(secrets / "learner"))
            procs.start("stats", a, "-c", STATS_WATCHER, RUN, router, str(stats),
                        str(secrets / "learner"))
            for i in range(2):
                procs.start(f"actor-{i}", b, "-m", "cli", "actor", *common, "--id", f"b-{i}",
                            "--credentials", str(secrets / f"actor.b-{i}"))

            def crossed():
                for name, proc in procs.procs:
                    if proc.poll() is not None:
                        pytest.fail(f"{name} exited with {proc.returncode}:\n{procs.log(name)[-3000:]}")
                rows = _rows(metrics)
                versions = rows[-1].get("actor_policy_versions", {}) if rows else {}
                trained = all(versions.get(f"b-{i}", 0) >= 2 for i in range(2))
                fed = stats.exists() and all(
                    json.loads(stats.read_text())["actors"].get(f"b-{i}", {}).get("chunks", 0) > 0
                    for i in range(2))
                return rows[-1] if trained and fed else None

            last = wait_for(crossed, timeout_s=240, every_s=1)
            assert last, (f"metrics: {_rows(metrics)[-1:]}; replay stats: "
                          f"{stats.read_text() if stats.exists() else None}; learner log:\n"
                          f"{procs.log('learner')[-2000:]}")
            per_actor = json.loads(stats.read_text())["actors"]

            # The link between the hosts down for 10 s: the run resumes by itself.
            ip("-n", b, "link", "set", vb, "down")
            time.sleep(10)
            ip("-n", b, "link", "set", vb, "up")
            restored = time.monotonic()
            now = json.loads(stats.read_text())["actors"]  # what reached the replay until now
            before = {a: now.get(a, {}).get("chunks", 0) for a in per_actor}

            def resumed():
                now = json.loads(stats.read_text())["actors"]
                rows = _rows(metrics)
                return (all(now.get(a, {}).get("chunks", 0) > before[a] + 2 for a in before)
                        and rows and rows[-1]["actors_alive"] == 2)

            assert wait_for(resumed, timeout_s=60, every_s=0.5), (
                f"not resumed 60 s after the link came back: {stats.read_text()}; "
                f"{_rows(metrics)[-1:]}")
            print(f"resumed {time.monotonic() - restored:.1f} s after the link came back")
        finally:
            procs.stop()
    assert not procs.left_behind(), f"processes left behind: {procs.left_behind()}"
    assert last["transitions"] > 0 and last["weights_version"] >= 2
    assert last["actors_alive"] == 2
    for i in range(2):
        assert per_actor[f"b-{i}"]["chunks"] > 0 and per_actor[f"b-{i}"].get("lost", 0) == 0
    assert last["replay_lost_chunks"] == 0
