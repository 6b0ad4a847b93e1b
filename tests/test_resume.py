"""A resumed run goes on learning: the restarted actor's chunks are stored, not duplicates."""
import json
import signal
import time

import pytest

from conftest import dino, wait_for

pytestmark = pytest.mark.slow


def _rows(path):
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _up(tmp_path, router, *extra):
    return dino("up", "--run", "res", "--router", router, "--runs-dir", str(tmp_path),
                "--log-interval-s", "2", "--min-size", "300", *extra)


def _stop(up) -> str:
    up.send_signal(signal.SIGTERM)
    out, _ = up.communicate(timeout=30)
    assert up.returncode == 0, out[-3000:]
    return out


def test_dino_up_resume_keeps_inserting_and_training(tmp_path, router_endpoint):
    metrics = tmp_path / "res" / "metrics.jsonl"
    up = _up(tmp_path, router_endpoint)
    try:
        trained = wait_for(lambda: [r for r in _rows(metrics) if r["updates"] >= 100],
                           timeout_s=150, every_s=1)
        assert trained, f"the first run did not train: {_rows(metrics)[-1:]}"
    finally:
        out = _stop(up)
    before = _rows(metrics)[-1]

    up = _up(tmp_path, router_endpoint, "--resume")
    resumed_at = time.monotonic()
    try:
        def growing():
            after = [r for r in _rows(metrics) if r["time"] > before["time"]]
            return [r for r in after if r["transitions"] > before["transitions"]
                    and r["updates"] > before["updates"] and r["env_steps"] > before["env_steps"]]
        grown = wait_for(growing, timeout_s=30, every_s=0.5)
        waited = time.monotonic() - resumed_at
    finally:
        out = _stop(up)
    assert grown, (f"no inserts and updates within 30 s of the resume; last rows: "
                   f"{_rows(metrics)[-3:]}\n{out[-3000:]}")
    row = grown[0]
    print(f"inserts and updates grew {waited:.1f} s after the resume")
    assert row["replay_duplicated_chunks"] == before["replay_duplicated_chunks"]
    assert row["weights_version"] > before["weights_version"]
