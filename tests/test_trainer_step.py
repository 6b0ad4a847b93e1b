"""Trainer.step, the learner's real training step, on a hand-built batch with known values:
n-step sums, s' taken from the frame chain, gamma ** steps, importance weights."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from learner.prefetch import batches_per_request, split
from learner.settings import LearnerSettings
from learner.trainer import Trainer
from proto.messages import STACK, Batch


class Probe(nn.Module):
    """Q(s, a) = scale * (a + 1) * pixel, the pixel at [0, 0] of the stack's newest frame / 255."""

    def __init__(self) -> None:
        super().__init__()
        self.scale = nn.Parameter(torch.ones(()))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        pixel = obs[:, -1, 0, 0].float() / 255
        return self.scale * pixel.unsqueeze(1) * torch.tensor([1.0, 2.0])


def _batch(prioritized: bool) -> tuple[Batch, dict]:
    n, k = 3, 3
    frames = np.zeros((n, STACK + k, 80, 80), np.uint8)
    values = np.arange(n * (STACK + k)).reshape(n, STACK + k) * 10 + 5  # distinct per frame
    frames[:, :, 0, 0] = values
    rewards = np.array([[0.1, 0.1, 0.1],    # all 3 steps taken
                        [0.1, 0.0, 0.0],    # 1 step only (fewer than n: the newest data)
                        [0.1, -1.0, 0.0]],  # a crash at the 2nd step
                       np.float32)
    steps = np.array([3, 1, 2], np.uint8)
    terminals = np.array([0, 0, 1], np.uint8)
    actions = np.array([0, 1, 0], np.uint8)
    probs = np.array([0.1, 0.2, 0.4], np.float32)
    batch = Batch(frames, actions, rewards, steps, terminals, np.full(n, 255, np.uint8),
                  np.zeros(n, np.float32), np.arange(n), probs, 10, prioritized)
    return batch, {"values": values, "rewards": rewards, "steps": steps, "terminals": terminals,
                   "actions": actions, "probs": probs}


@pytest.mark.parametrize("prioritized", [False, True])
def test_step_on_known_values(prioritized):
    gamma, beta = 0.99, 0.4
    trainer = Trainer(LearnerSettings(device="cpu", gamma=gamma, n_step=3, beta=beta), Probe())
    batch, b = _batch(prioritized)
    pixel = b["values"] / 255
    # By hand: Q(s) from frame 3 (the newest of s = frames 0..3); s' = frames k..k+3 after k
    # steps, so its newest frame is k + 3; the DQN target's best action is 1 (Q doubles).
    q = np.array([(b["actions"][i] + 1) * pixel[i, 3] for i in range(3)])
    y = np.array([
        0.1 + 0.1 * gamma + 0.1 * gamma ** 2 + gamma ** 3 * 2 * pixel[0, 3 + 3],
        0.1 + gamma * 2 * pixel[1, 3 + 1],
        0.1 - 1.0 * gamma,  # terminal: no bootstrap
    ])
    w = np.ones(3)
    if prioritized:
        w = (10 * b["probs"]) ** -beta
        w = w / w.max()
    loss = trainer.step(batch)
    assert loss == pytest.approx(float(np.mean(w * (q - y) ** 2)), rel=1e-5)
    np.testing.assert_allclose(trainer.last_td.numpy(), np.abs(q - y), rtol=1e-5)
    assert trainer.updates == 1 and trainer.samples == 3
    assert trainer.online.scale.item() != 1.0, "the step moved the network"


def test_a_request_of_several_batches_is_split_into_batches_of_the_batch_size():
    """The learner draws batches_per_request batches in one request and trains on each
    alone: every per-transition array is sliced, the draw's size and kind kept."""
    batch, _ = _batch(prioritized=True)
    parts = split(batch, 2)
    assert [len(p) for p in parts] == [2, 1]
    for name in ("frames", "actions", "rewards", "steps", "terminals", "next_actions",
                 "next_epsilons", "ids", "probs"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(batch, name))
    assert all(p.size == batch.size and p.prioritized and p.n_step == 3 for p in parts)
    assert split(batch, 3) == [batch]
    assert batches_per_request(LearnerSettings(batch_size=32, batches_per_request=4)) == 4
    # Never more than a request may ask for (MAX_BATCH transitions), and at least one batch.
    assert batches_per_request(LearnerSettings(batch_size=200, batches_per_request=4)) == 2
    assert batches_per_request(LearnerSettings(batch_size=512, batches_per_request=4)) == 1


def test_a_training_process_has_subnormal_floats_flushed_to_zero():
    # In a process of its own: the flag is the thread's (and then its new threads'), and
    # would reach every later test of this one (hypothesis refuses to run without subnormals).
    code = """
import threading
import torch
from learner.settings import LearnerSettings
from learner.trainer import configure_torch
tiny = torch.tensor([1e-39])  # subnormal in float32
before = (tiny * 1.0).item()
configure_torch(LearnerSettings(device="cpu"))
seen = []
t = threading.Thread(target=lambda: seen.append((tiny * 1.0).item() == 0.0))
t.start(); t.join()
print(before != 0.0, (tiny * 1.0).item() == 0.0, seen == [True], torch.get_num_threads() == 1)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parent.parent, timeout=120)
    assert out.stdout.split() == ["True"] * 4, out.stderr[-2000:]
