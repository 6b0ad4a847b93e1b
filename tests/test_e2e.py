"""The whole loop, for real: Chromium actor -> Zenoh -> replay -> learner -> weights -> actor.
(Whether it learns is tests/test_learning.py's, against an untrained network.)"""
import json
import re
import signal
import time

from cli.up import STOP_GRACE_S
from learner.settings import LearnerSettings
from conftest import browser_descendants, dino, still_running, wait_for


def _rows(path):
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_whole_loop_trains_delivers_weights_and_stops_cleanly(tmp_path, router_endpoint):
    metrics = tmp_path / "e2e" / "metrics.jsonl"
    up = dino("up", "--actors", "1", "--run", "e2e", "--router", router_endpoint,
              "--runs-dir", str(tmp_path), "--log-interval-s", "3", "--min-size", "300",
              "--eval-interval-s", "5", "--eval-episodes", "2", "--eval-max-steps", "30")
    try:
        # Trained weights (v2 comes after the learner's first 50 updates) reach the actor, two
        # windows see its env steps (the first window may already hold v2 on a slow machine),
        # and the actor has answered an evaluation round.
        def done():
            rows = _rows(metrics)
            return rows if (len(rows) >= 2 and rows[-1]["env_steps"] > rows[0]["env_steps"]
                            and max(rows[-1]["actor_policy_versions"].values() or [0]) >= 2
                            and (rows[-1]["eval_round"] or 0) >= 1) else None
        rows = wait_for(done, timeout_s=150, every_s=1)
        assert rows, f"no trained weights reached the actor; metrics rows: {_rows(metrics)}"
        browsers = browser_descendants(up.pid)
        assert browsers, "the actor runs a Chromium"
        stopped_at = time.monotonic()
        up.send_signal(signal.SIGTERM)
        out, _ = up.communicate(timeout=30)
        # What dino up promises: SIGTERM, then SIGKILL of what is left after its grace.
        assert time.monotonic() - stopped_at < STOP_GRACE_S + 2, "dino up took too long to stop"
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 0, out[-3000:]
    assert not still_running(browsers), "Chromium or chromedriver left behind"

    rows = _rows(metrics)
    last = rows[-1]
    assert last["transitions"] > 300, "transitions reached the replay"
    assert last["replay_size"] > 300
    assert last["updates"] > 0 and last["samples"] == LearnerSettings().batch_size * last["updates"]
    assert last["weights_version"] >= 2
    assert last["actors_alive"] == 1 or any(r["actors_alive"] == 1 for r in rows)
    steps = [r["env_steps"] for r in rows]
    assert steps == sorted(steps) and steps[-1] > steps[0], f"env_steps must grow: {steps}"
    for key in ("time", "env_steps", "env_steps_per_s", "transitions_per_s", "updates",
                "updates_per_s", "samples_per_s", "replay_size", "episodes", "score_mean10",
                "score_max", "epsilon", "loss", "weights_version", "actors_alive"):
        assert key in last, key
    assert last["episodes"] > 0 and last["score_max"] > 0
    assert "Logging error" not in out and "Traceback" not in out, out[-3000:]
    lines = re.findall(r"^.*learner INFO .*window \| env [\d.]+ steps/s.*$", out, re.M)
    assert len(lines) >= len(rows) - 1, "the learner log shows throughput every window"

    # Authenticated by default: the run's credentials are private to its owner, and not one
    # password reaches a log, a metric, run.json or a TensorBoard file.
    secrets = tmp_path / "e2e" / "secrets"
    assert secrets.stat().st_mode & 0o777 == 0o700
    files = sorted(p for p in secrets.iterdir())
    assert {p.name for p in files} >= {"users", "learner", "replay", "actor", "actor.actor-0"}
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in files)
    passwords = [p.read_text().strip().split(":", 1)[1] for p in files if p.name != "users"]
    written = [out.encode()] + [p.read_bytes() for p in (tmp_path / "e2e").rglob("*")
                                if p.is_file() and secrets not in p.parents]
    for password in passwords:
        assert not any(password.encode() in blob for blob in written), "a password was written out"
    assert "router listening on" in out and "users from" in out

    # Evaluation while training: the round's figures in the log and the metrics, the best
    # round's weights in best/, which dino eval plays.
    evaluated = [r for r in rows if r["eval_round"]]
    assert evaluated[-1]["eval_episodes"] == 2 and evaluated[-1]["eval_actor"] == "actor-0"
    assert all(1 <= evaluated[-1][k] for k in ("eval_max_steps", "eval_length_mean"))
    assert re.search(r"learner INFO +eval round 1 \(actor-0, weights v\d+, 2 episodes, cap 30", out), out[-3000:]
    best = tmp_path / "e2e" / "best"
    assert evaluated[-1]["eval_best_round"] >= 1 and (best / "weights.msgpack").is_file()
    played = dino("eval", "--policy", str(best), "--episodes", "1", "--max-steps", "20",
                  "--no-progress")
    out, _ = played.communicate(timeout=120)
    assert played.returncode == 0 and "score mean" in out, out[-2000:]
