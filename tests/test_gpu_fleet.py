"""scripts/gpu-fleet.sh, on this machine's CPU until a GPU is lent: the central host's side
against a small browserless fleet, its figures in one JSON line."""
import json
import subprocess

import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow


def test_the_gpu_fleet_script_measures_the_learner_against_fleets():
    out = subprocess.run(["bash", "scripts/gpu-fleet.sh", "--device", "cpu", "--actors", "2,4",
                          "--seconds", "8"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["auto_picks"] == ("cuda" if result["cuda_available"] else "cpu")
    assert [r["actors"] for r in result["runs"]] == [2, 4]
    for r in result["runs"]:
        assert r["device"] == "cpu" and r["updates_per_s"] > 0 and r["stored_per_s"] > 0, r
