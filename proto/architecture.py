"""The Q-network's architecture without torch: its ids, its layers, its parameters as numpy.

An actor needs only this to act on the weights it receives (``actor/inference.py``), so it
starts without importing torch; ``network.py`` builds the torch module from the same layers.
"""
from __future__ import annotations

import numpy as np

from .messages import FRAME_H, FRAME_W, STACK, Weights

CONVS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))
"""The paper's convolutions, (out channels, kernel, stride) each, every one followed by ReLU."""
HIDDEN = 512
"""Units of the dense layer after them."""
DENSE = f"features.{2 * len(CONVS) + 1}"
"""The dense layer's name: QNetwork.features is conv, ReLU, ..., flatten, dense, ReLU."""


class WeightsMismatch(ValueError):
    pass


def architecture_id(n_actions: int, dueling: bool = False) -> str:
    return f"{'dueling-' if dueling else ''}nature-cnn-{STACK}x{FRAME_H}x{FRAME_W}-a{n_actions}"


def parse_architecture(arch: str) -> tuple[int, bool]:
    """(n_actions, dueling) of an architecture id; WeightsMismatch if it names none."""
    dueling, _, rest = arch.rpartition("nature-cnn-")
    try:
        n_actions = int(rest.rsplit("-a", 1)[1])
    except (IndexError, ValueError):
        n_actions = 0
    if n_actions < 1 or architecture_id(n_actions, dueling == "dueling-") != arch:
        raise WeightsMismatch(f"unknown architecture {arch!r}")
    return n_actions, dueling == "dueling-"


def conv_sides() -> list[int]:
    """The side of each convolution's output, from the 80x80 input: 19, 8, 6."""
    sides, side = [], FRAME_H
    for _, kernel, stride in CONVS:
        side = (side - kernel) // stride + 1
        sides.append(side)
    return sides


def parameter_shapes(n_actions: int, dueling: bool) -> dict[str, tuple[int, ...]]:
    """Every parameter's name (as in QNetwork's state_dict) and shape."""
    shapes, channels = {}, STACK
    for i, (out, kernel, _) in enumerate(CONVS):
        shapes[f"features.{2 * i}.weight"] = (out, channels, kernel, kernel)
        shapes[f"features.{2 * i}.bias"] = (out,)
        channels = out
    shapes[f"{DENSE}.weight"] = (HIDDEN, channels * conv_sides()[-1] ** 2)
    shapes[f"{DENSE}.bias"] = (HIDDEN,)
    shapes["head.weight"], shapes["head.bias"] = (n_actions, HIDDEN), (n_actions,)
    if dueling:
        shapes["value.weight"], shapes["value.bias"] = (1, HIDDEN), (1,)
    return shapes


def arrays(msg: Weights) -> dict[str, np.ndarray]:
    """The parameters a Weights message carries, checked against its architecture."""
    shapes = parameter_shapes(*parse_architecture(msg.arch))
    if set(shapes) != set(msg.tensors):
        raise WeightsMismatch("parameter names differ")
    out = {}
    for name, (_, shape, raw) in msg.tensors.items():
        if tuple(shape) != shapes[name]:
            raise WeightsMismatch(f"{name}: shape {tuple(shape)} != {shapes[name]}")
        out[name] = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
    return out


def initial_parameters(n_actions: int, dueling: bool, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random parameters, uniform in +-1/sqrt(fan in) as torch's layers start."""
    out = {}
    for name, shape in parameter_shapes(n_actions, dueling).items():
        fan_in = int(np.prod(shape[1:])) if name.endswith("weight") else None
        if fan_in is None:  # a bias: the fan in of its weight
            fan_in = int(np.prod(out[name[:-4] + "weight"].shape[1:]))
        bound = 1.0 / np.sqrt(fan_in)
        out[name] = rng.uniform(-bound, bound, shape).astype(np.float32)
    return out
