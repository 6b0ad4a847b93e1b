"""kill -9 at random moments while checkpoints and snapshots are written: never a file
that blocks a restart."""
import random
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from learner import checkpoint
from learner.settings import LearnerSettings
from learner.trainer import Trainer
from replay.table import Table

pytestmark = pytest.mark.slow

WRITER = """
import sys, itertools
from pathlib import Path
import numpy as np
from bench.common import random_chunks
from learner import checkpoint
from learner.settings import LearnerSettings
from learner.trainer import Trainer
from replay.table import Table
out = Path(sys.argv[1])
trainer = Trainer(LearnerSettings(device="cpu"))
table = Table(5000)
for c in random_chunks("w", 200, steps=32):
    table.add(c.actor, c.frames, c.first, c.actions, c.rewards, c.terminals, c.epsilons)
print("ready", flush=True)
for i in itertools.count():
    checkpoint.save(out / "checkpoints", trainer, i + 1, {"episodes": i})
    table.save(out / "replay.npz", {"round": i})
"""


def test_kill_during_writes_never_blocks_a_restart(tmp_path):
    rng = random.Random(0)
    for attempt in range(20):
        writer = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], cwd=ROOT,
                                  stdout=subprocess.PIPE, text=True)
        assert writer.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.0, 1.5))
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        # Whatever the moment, a restart reads both files (or finds none yet).
        if checkpoint.exists(tmp_path / "checkpoints"):
            state = checkpoint.load(tmp_path / "checkpoints", Trainer(LearnerSettings(device="cpu")))
            assert state["weights_version"] >= 1
        if (tmp_path / "replay.npz").is_file():
            assert Table(5000).load(tmp_path / "replay.npz")["round"] >= 0
    assert checkpoint.exists(tmp_path / "checkpoints") and (tmp_path / "replay.npz").is_file()
