"""The Q-network whose parameters the Weights message carries.

It lives in the contract because actors and learner must agree on it exactly: a
Weights message names its architecture id, and a receiver rejects any other.
"""
from __future__ import annotations

import torch
from torch import nn

from .architecture import (CONVS, HIDDEN, WeightsMismatch, architecture_id, arrays, conv_sides,
                           parse_architecture)
from .messages import STACK, Weights

__all__ = ["QNetwork", "WeightsMismatch", "architecture_id", "load_weights", "to_weights"]


class QNetwork(nn.Module):
    """The paper's network: 3 conv layers, a dense layer, one Q value per action
    (``architecture.CONVS`` and ``HIDDEN``).

    Input: uint8 stacks (B, 4, 80, 80), scaled to [0, 1] inside. With ``dueling`` the
    dense layer feeds separate value and advantage heads.
    """

    def __init__(self, n_actions: int = 2, dueling: bool = False) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.dueling = dueling
        self.arch = architecture_id(n_actions, dueling)
        layers, channels = [], STACK
        for out, kernel, stride in CONVS:
            layers += [nn.Conv2d(channels, out, kernel, stride=stride), nn.ReLU()]
            channels = out
        self.features = nn.Sequential(
            *layers, nn.Flatten(),
            nn.Linear(channels * conv_sides()[-1] ** 2, HIDDEN), nn.ReLU(),
        )
        self.head = nn.Linear(HIDDEN, n_actions)
        self.value = nn.Linear(HIDDEN, 1) if dueling else None

    @classmethod
    def for_arch(cls, arch: str) -> "QNetwork":
        """A network of the architecture a Weights message names; WeightsMismatch if none."""
        return cls(*parse_architecture(arch))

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


def load_weights(net: QNetwork, msg: Weights) -> None:
    """Load ``msg`` into ``net``; WeightsMismatch if it is for another architecture."""
    if msg.arch != net.arch:
        raise WeightsMismatch(f"weights for {msg.arch}, network is {net.arch}")
    net.load_state_dict({name: torch.from_numpy(a) for name, a in arrays(msg).items()})
