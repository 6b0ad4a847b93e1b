"""The learner as a service on real Zenoh: weights on the wire, checkpoints, --resume."""
import json
import signal

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import pytest

from conftest import dino, wait_for
from learner.settings import LearnerSettings
from proto.keys import Keys
from proto.messages import Weights, decode
from proto.network import QNetwork
from proto.transport import open_client
from synthetic import SyntheticActor

pytestmark = pytest.mark.slow


def _rows(path):
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def _served(rows):
    """The distinct totals of transitions the replay served, as the learner's rows report."""
    return {r["replay_sampled"] for r in rows} - {0}


def _stop(proc, timeout=20):
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-2000:]
    return out


def test_weights_checkpoints_and_resume(tmp_path, router_endpoint):
    run = "svc"
    common = ["--router", router_endpoint, "--run", run]
    learner_args = ["learner", *common, "--runs-dir", str(tmp_path), "--log-interval-s", "1",
                    "--weights-every", "10", "--checkpoint-every", "40"]
    metrics = tmp_path / run / "metrics.jsonl"
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", *common, "--min-size", "100")
    learner = dino(*learner_args, "--resume", "auto")  # nothing to resume yet: a new run
    try:
        with SyntheticActor(router_endpoint, run) as actor:
            assert wait_for(lambda: any(r["updates"] >= 60 for r in _rows(metrics)), 90), \
                _rows(metrics)
            # A newcomer gets the current weights at once, by query.
            with open_client(router_endpoint) as s:
                replies = [r.ok for r in s.get(Keys(run).weights_latest, timeout=5) if r.ok]
            latest = decode(replies[0].payload.to_bytes(), Weights)
            assert latest.version >= 2 and latest.arch == QNetwork(
                LearnerSettings().n_actions, LearnerSettings().dueling).arch
            _stop(learner)
            first = _rows(metrics)
            assert (tmp_path / run / "checkpoints" / "learner.pt").is_file()

            learner = dino(*learner_args, "--resume")
            assert wait_for(lambda: len(_rows(metrics)) > len(first) + 2, 60)
            _stop(learner)
            rows = _rows(metrics)
            actor_steps = actor.env_steps
    finally:
        for proc in (learner, replay, router):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()

    assert rows[: len(first)] == first, "metrics.jsonl is appended, not overwritten"
    before, after = first[-1], rows[len(first):]
    assert after[0]["updates"] >= before["updates"], "update counter goes on"
    assert after[0]["weights_version"] > before["weights_version"], "versions keep increasing"
    assert after[-1]["updates"] > before["updates"]
    assert before["env_steps"] <= after[0]["env_steps"] <= actor_steps, "env steps not double-counted"
    assert after[0]["episodes"] >= before["episodes"]
    assert all(r["policy_lag"] is None or r["policy_lag"] >= 0 for r in rows)
    # The share of each window spent waiting for batches: a fraction, from the learner's clock.
    waits = [r["batch_wait_fraction"] for r in rows if not r["partial"]]
    assert waits and all(0 <= w <= 1.01 for w in waits), waits

    events = EventAccumulator(str(tmp_path / run))
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    for tag in ("charts/episodic_return", "charts/episode_length", "charts/SPS", "charts/epsilon",
                "losses/td_loss", "losses/q_values", "replay/size", "replay/samples_per_insert",
                "weights/policy_lag", "charts/batch_wait_fraction"):
        assert tag in scalars, tag
    assert "settings" in "".join(events.Tags()["tensors"]), "settings recorded as text"


def test_a_killed_learner_goes_on_above_every_version_it_published(tmp_path, router_endpoint):
    """Killed after broadcasts that no checkpoint holds and no actor acts with (this actor
    always says v1), a restarted learner still never repeats a version."""
    run = "kill"
    common = ["--router", router_endpoint, "--run", run]
    learner_args = ["learner", *common, "--runs-dir", str(tmp_path), "--resume", "auto",
                    "--weights-every", "5", "--checkpoint-every", "40", "--checkpoint-interval-s", "0"]
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", *common, "--min-size", "100", "--snapshot-interval-s", "0")
    learner = dino(*learner_args)
    versions: list[int] = []
    through_shm: list[bool] = []  # each broadcast: a reference to the learner's pool?

    def on_weights(m) -> None:
        through_shm.append(m.payload.as_shm() is not None)
        versions.append(decode(m.payload.to_bytes(), Weights).version)

    try:
        with SyntheticActor(router_endpoint, run), open_client(router_endpoint) as s:
            s.declare_subscriber(Keys(run).weights, on_weights)
            # Past the checkpoint at 40 updates, and 2 or more broadcasts beyond it.
            assert wait_for(lambda: versions and versions[-1] >= 40 // 5 + 3, 120), versions
            # The first (or first few, on a loaded machine) make the pool, over TCP; once
            # broadcasts come through it, they keep coming through it.
            assert True in through_shm, "no broadcast came through shared memory"
            assert all(through_shm[through_shm.index(True):]), f"back to TCP: {through_shm}"
            learner.kill()
            learner.communicate()
            before = list(versions)
            learner = dino(*learner_args)
            assert wait_for(lambda: len(versions) > len(before), 60), "no weights after the restart"
    finally:
        for proc in (learner, replay, router):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert versions[len(before)] > max(before), (before[-3:], versions[len(before):][:3])


def test_prioritized_n_step_training_over_zenoh(tmp_path, router_endpoint):
    run = "per"
    common = ["--router", router_endpoint, "--run", run]
    metrics = tmp_path / run / "metrics.jsonl"
    procs = [dino("router", "--listen", router_endpoint, "--auth", "off"),
             dino("replay", *common, "--min-size", "100", "--prioritized", "--alpha", "0.6",
                  "--samples-per-insert", "0", "--snapshot-interval-s", "0"),
             dino("learner", *common, "--runs-dir", str(tmp_path), "--log-interval-s", "1",
                  "--n-step", "3", "--algo", "ddqn", "--dueling", "--loss", "huber",
                  "--max-grad-norm", "10", "--batches-per-request", "4")]
    try:
        with SyntheticActor(router_endpoint, run):
            def trained():
                rows = _rows(metrics)
                return (rows and rows[-1]["updates"] >= 30
                        and rows[-1]["replay_priorities_updated"] >= LearnerSettings().batch_size * 20
                        and len(_served(rows)) >= 4)
            assert wait_for(trained, 90), _rows(metrics)[-1:]
        for proc in reversed(procs):
            _stop(proc)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    # The last window with updates in it (the final, shorter one may have none).
    last = [r for r in _rows(metrics) if r["loss"] is not None][-1]
    assert last["loss"] == last["loss"] and last["updates"] >= 30, "a finite loss"
    # Each request drew 4 batches (the replay counts what it served), each a gradient step.
    size = LearnerSettings().batch_size
    served = _served(_rows(metrics))
    assert all(n % (4 * size) == 0 for n in served), served
    assert last["samples"] == last["updates"] * size
