"""A sharded replay, its pure parts: which shard an actor's chunks go to, the keys of each
shard, the learner's draw in proportion to the shards' sizes, and the learner's counters
of several shards, each with its own restarts."""
import logging
import time

import numpy as np

from learner.fleet import FleetCounters
from learner.metrics import MetricsLog
from learner.prefetch import choose_shard
from proto.keys import Keys, shard_of
from proto.messages import ReplayStats


def test_an_actor_s_shard_is_fixed_by_its_id():
    assert [shard_of(f"actor-{i}", 2) for i in range(4)] == [0, 1, 0, 1]
    assert [shard_of(f"host-a-{i}", 3) for i in range(6)] == [0, 1, 2, 0, 1, 2]
    assert shard_of("7", 4) == 3 and shard_of("anything", 1) == 0
    assert shard_of("actor-x", 5) == shard_of("actor-x", 5)  # CRC-32 of the id: stable
    spread = {shard_of(f"{c}{d}x", 4) for c in "abcdefgh" for d in "abcd"}
    assert spread == {0, 1, 2, 3}


def test_each_shard_has_keys_of_its_own_and_the_wildcard_covers_them_all():
    one, two, every = Keys("r"), Keys("r", 1), Keys("r", None)
    assert one.transitions("a") == "dino/r/replay/0/transitions/a"
    assert two.credit == "dino/r/replay/1/credit" and two.sample == "dino/r/replay/1/sample"
    assert two.priorities == "dino/r/replay/1/priorities"
    assert every.replay_stats == "dino/r/replay/*/stats"
    assert every.all_transitions == "dino/r/replay/*/transitions/*"
    assert one.weights == two.weights, "the learner's keys are no shard's"


def test_the_learner_draws_from_each_shard_in_proportion_to_its_size():
    rng = np.random.default_rng(0)
    draws = [choose_shard({0: 1000, 1: 3000}, rng) for _ in range(4000)]
    assert abs(draws.count(1) / len(draws) - 0.75) < 0.03
    assert {choose_shard({0: 0, 2: 0}, rng) for _ in range(50)} == {0, 2}
    assert choose_shard({}, rng) is None


def _stats(incarnation, size, inserted, at_start=0, actors=None):
    return ReplayStats(size, 10_000, inserted, 2 * inserted, {"bad_shape": 1}, actors or {},
                       {"sample": 3}, 0, {"chunks": inserted // 32}, incarnation, at_start, 0)


def test_the_learner_sums_the_shards_and_counts_each_one_s_restart_apart(caplog):
    fleet = FleetCounters()
    keys = [Keys("r", i).replay_stats for i in range(2)]
    fleet._on_replay(_stats(10, 500, 600, actors={"actor-0": {"policy_version": 3}}), keys[0])
    fleet._on_replay(_stats(20, 300, 400, actors={"actor-1": {"policy_version": 4}}), keys[1])
    row = fleet.snapshot(weights_version=5)
    assert row["replay_size"] == 800 and row["transitions"] == 1000
    assert row["replay_sampled"] == 2000 and row["replay_rejected"] == {"bad_shape": 2}
    assert row["replay_rate_limited"] == {"sample": 6}
    assert row["replay_shards"] == {
        "0": {"size": 500, "inserted": 600, "sampled": 1200, "answering": True},
        "1": {"size": 300, "inserted": 400, "sampled": 800, "answering": True}}
    fleet.alive = {"actor-0", "actor-1"}
    assert fleet.snapshot(weights_version=5)["policy_lag"] == 2
    # Shard 1 restarts from a snapshot of 250 inserted: the 150 after it are lost, shard 0's
    # counters are untouched.
    with caplog.at_level(logging.WARNING, logger="learner"):
        fleet._on_replay(_stats(21, 250, 250, at_start=250), keys[1])
    assert "replay shard 1 restarted" in caplog.text
    row = fleet.snapshot(weights_version=5)
    assert (row["replay_lost_transitions"], row["replay_restarts"]) == (150, 1)
    assert row["transitions"] == 600 + 250 + 150
    # What a checkpoint keeps comes back per shard.
    again = FleetCounters(fleet.carried())
    again._on_replay(_stats(21, 260, 260, at_start=250), keys[1])
    assert again.snapshot(weights_version=5)["replay_lost_transitions"] == 150
    # A malformed key is rejected and counted, never a shard.
    fleet._on_replay(_stats(30, 1, 1), "dino/r/replay/x/stats")
    assert fleet.rejections.snapshot() == {"bad_field_value": 1} and set(fleet.shards) == {0, 1}


def test_a_checkpoint_of_before_the_shards_is_shard_0_s():
    fleet = FleetCounters({"replay": {"lost": 7, "restarts": 1, "incarnation": 10,
                                      "last": [100, 200]}})
    fleet._on_replay(_stats(10, 90, 120), Keys("r").replay_stats)
    assert fleet.snapshot(weights_version=1)["replay_lost_transitions"] == 7


def test_a_shard_gone_quiet_is_left_out_of_the_draw():
    fleet = FleetCounters()
    for i in range(2):
        fleet._on_replay(_stats(1 + i, 100 * (i + 1), 100), Keys("r", i).replay_stats)
    assert fleet.shard_sizes() == {0: 100, 1: 200}
    fleet.shards[1].heard = time.monotonic() - 10
    assert fleet.shard_sizes() == {0: 100}
    assert fleet.snapshot(weights_version=1)["replay_shards"]["1"]["answering"] is False


def test_the_log_gives_each_shard_s_size_and_insert_rate(tmp_path, caplog):
    fleet = FleetCounters()
    metrics = MetricsLog(tmp_path, now=0.0)
    counters = {"updates": 0, "samples": 0, "batch_wait_s": 0.0, "loss": None, "epsilon": 0.1,
                "weights_version": 1, "q_values": None}
    with caplog.at_level(logging.INFO, logger="learner"):
        for t, inserted in ((10.0, (100, 50)), (20.0, (300, 70))):
            for i, n in enumerate(inserted):
                fleet._on_replay(_stats(1 + i, n, n), Keys("r", i).replay_stats)
            row = metrics.record(t, {**fleet.snapshot(weights_version=1), **counters})
    metrics.close()
    assert row["replay_shards"]["0"]["inserts_per_s"] == 20.0
    assert row["replay_shards"]["1"]["inserts_per_s"] == 2.0
    assert "replay shards: 0: size 300 in 20.0/s | 1: size 70 in 2.0/s" in caplog.text
