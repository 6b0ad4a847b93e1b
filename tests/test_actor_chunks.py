"""A real actor's chunks reach a replay compressed, and the replay stores every one."""
import signal

import msgpack
import pytest

from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import FRAME_BYTES, ReplayStats, decode
from proto.transport import open_client

pytestmark = pytest.mark.slow


def test_a_real_actors_chunks_reach_the_replay_compressed(router_endpoint, tmp_path):
    """Each chunk is version 4 with its frames as one zstd frame, all of them together at
    most a twentieth of their raw bytes; the replay decodes and stores each (counted among
    its streams' chunks) and rejects none."""
    run, keys = "achunks", Keys("achunks")
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", "--router", router_endpoint, "--run", run, "--runs-dir", str(tmp_path),
                  "--samples-per-insert", "0", "--snapshot-interval-s", "0")
    actor = dino("actor", "--router", router_endpoint, "--run", run, "--id", "c-0")
    wires: list[dict] = []
    stats: list[ReplayStats] = []
    try:
        with open_client(router_endpoint) as session:
            session.declare_subscriber(keys.all_transitions,
                                       lambda s: wires.append(msgpack.unpackb(s.payload.to_bytes())))
            session.declare_subscriber(keys.replay_stats,
                                       lambda s: stats.append(decode(s.payload, ReplayStats)))
            assert wait_for(lambda: len(wires) >= 20, 90, 0.2), f"{len(wires)} chunks came"
            assert wait_for(lambda: stats and stats[-1].streams.get("chunks", 0) >= 20, 30), \
                stats[-1:] or "no replay stats"
    finally:
        for proc in (actor, replay, router):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=30)
    assert actor.returncode == 0
    assert {(w["v"], w["codec"]) for w in wires} == {(4, "zstd")}
    raw = sum(w["n"] * FRAME_BYTES for w in wires)
    assert sum(len(w["frames"]) for w in wires) <= raw / 20
    assert stats[-1].rejected == {} and stats[-1].inserted > 0
