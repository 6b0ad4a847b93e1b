"""The soak, as a test: kill -9 of a random service (actor, replay, learner, router) every
16 s of a training `dino up` (bench/soak.py, shorter): no chunk lost, at most a second of
inserts lost per replay kill, nothing stored twice; the replay in 2 shards."""
import pytest

from bench.soak import SERVICES, soak

pytestmark = pytest.mark.slow


def test_nothing_accepted_is_lost_while_services_are_killed_at_random(tmp_path):
    # Checkpoints every 5 s: a killed learner's counters go on from at most 5 s before. The
    # replay in 2 shards, an actor each: a replay kill is one shard's.
    figures = soak(tmp_path, seconds=130, every_s=16, actors=2, seed=1,
                   flags=["--checkpoint-interval-s", "5", "--replay-shards", "2"])
    print("figures:", figures)
    assert all(figures["kills"][name] >= 1 for name in SERVICES), figures["kills"]
    assert figures["replay_restarts"] == figures["kills"]["replay"]
    assert figures["replay_lost_chunks"] == 0
    assert figures["lost_seconds_per_replay_kill"] <= 1.0
    assert figures["replay_duplicated_chunks"] == 0, "a chunk came twice, not as a resend"
    # A killed actor loses what it had not published: at most its chunk being filled.
    assert figures["actor_unsent_lost_steps"] <= 32 * figures["kills"]["actor"]
    assert figures["replay_log_torn"] <= figures["kills"]["replay"]
