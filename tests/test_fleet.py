"""`dino bench fleet`, short: 2 hosts x 4 actors behind shaped links, each host with its own
router, a browser actor beside them, a replay in 2 shards and the learner, for 30 s. Nothing
is lost uncounted, a weights broadcast crosses each host's link once, and a transition
crosses it in at most 1/20 of its raw 6,400 bytes."""
import os
import shutil

import pytest

from bench.fleet import run_fleet

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
    pytest.mark.skipif(shutil.which("tc") is None or shutil.which("ip") is None,
                       reason="needs iproute2's ip and tc"),
]


def test_a_small_fleet_behind_shaped_links(tmp_path):
    r = run_fleet(hosts=2, per_host=4, seconds=30, rate=450, shards=2, link="1gbit",
                  browser=True, warmup_s=10, work=tmp_path)
    assert not r["services_died"], r
    assert "tbf" in r["link_qdisc"] and "rate 1Gbit" in r["link_qdisc"], r["link_qdisc"]
    assert r["uncounted_lost"] == 0 and r["chunks_lost"] == 0, r
    assert r["offered"] > 30 * 450 and r["stored"] > 0, r
    assert r["stored_per_s"] > 1000 and r["updates_per_s"] > 0, r
    assert all(0 < b <= 320 for b in r["bytes_per_transition_up"]), r
    assert r["weights_broadcasts"] > 0, r
    assert all(0.5 <= c <= 1.1 for c in r["weights_copies_per_link_per_broadcast"]), r
    shards = r["replay_shards"]
    assert set(shards) == {"0", "1"} and all(s["inserted"] > 0 for s in shards.values()), shards
