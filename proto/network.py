"""The Q-network whose parameters the Weights message carries.

It lives in the contract because actors and learner must agree on it exactly: a
Weights message names its architecture id, and a receiver rejects any other.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .messages import FRAME_H, FRAME_W, STACK, Weights


def architecture_id(n_actions: int, dueling: bool = False) -> str:
    return f"{'dueling-' if dueling else ''}nature-cnn-{STACK}x{FRAME_H}x{FRAME_W}-a{n_actions}"


class QNetwork(nn.Module):
    """The paper's network: 3 conv layers, a dense layer, one Q value per action.

    Input: uint8 stacks (B, 4, 80, 80), scaled to [0, 1] inside. With ``dueling`` the
    dense layer feeds separate value and advantage heads.
    """

    def __init__(self, n_actions: int = 2, dueling: bool = False) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.dueling = dueling
        self.arch = architecture_id(n_actions, dueling)
        self.features = nn.Sequential(
            nn.Conv2d(STACK, 32, 8, stride=4), nn.ReLU(),  # 80 -> 19
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),  # 19 -> 8
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),  # 8 -> 6
            nn.Flatten(),
            nn.Linear(64 * 6 * 6, 512), nn.ReLU(),
        )
        self.head = nn.Linear(512, n_actions)
        self.value = nn.Linear(512, 1) if dueling else None

    @classmethod
    def for_arch(cls, arch: str) -> "QNetwork":
        """A network of the architecture a Weights message names; WeightsMismatch if none."""
        dueling, _, rest = arch.rpartition("nature-cnn-")
        try:
            net = cls(int(rest.rsplit("-a", 1)[1]), dueling=dueling == "dueling-")
        except (IndexError, ValueError):
            net = None
        if net is None or net.arch != arch:
            raise WeightsMismatch(f"unknown architecture {arch!r}")
        return net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.features(obs.float() / 255.0)
        q = self.head(h)
        if self.value is not None:
            q = self.value(h) + q - q.mean(dim=1, keepdim=True)
        return q


def to_weights(net: QNetwork, version: int) -> Weights:
    tensors = {}
    for name, t in net.state_dict().items():
        a = t.detach().to("cpu", torch.float32).contiguous().numpy()
        tensors[name] = ("<f4", a.shape, a.astype("<f4", copy=False).tobytes())
    return Weights(version=version, arch=net.arch, tensors=tensors)


class WeightsMismatch(ValueError):
    pass


def load_weights(net: QNetwork, msg: Weights) -> None:
    """Load ``msg`` into ``net``; WeightsMismatch if it is for another architecture."""
    if msg.arch != net.arch:
        raise WeightsMismatch(f"weights for {msg.arch}, network is {net.arch}")
    own = net.state_dict()
    if set(own) != set(msg.tensors):
        raise WeightsMismatch("parameter names differ")
    state = {}
    for name, (_, shape, raw) in msg.tensors.items():
        if tuple(own[name].shape) != tuple(shape):
            raise WeightsMismatch(f"{name}: shape {tuple(shape)} != {tuple(own[name].shape)}")
        state[name] = torch.from_numpy(np.frombuffer(raw, dtype="<f4").reshape(shape).copy())
    net.load_state_dict(state)
