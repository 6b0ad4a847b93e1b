"""The actor's forward pass: ``proto.network.QNetwork`` for one observation, in numpy
(so that an actor never imports torch: it starts seconds sooner).

An actor scores one stack at a time, between two browser round trips, on one core. At
batch 1 torch's per-operator cost and its small-matrix kernels dominate, and the same layers
as numpy matrix products are faster (docs/benchmarks.md, "`dino bench env`"). Results equal
torch's to float32 rounding (tests/test_inference.py).
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import as_strided

from proto.architecture import CONVS, DENSE
from proto.messages import FRAME_H, FRAME_W, STACK

_S1 = CONVS[0][2]  # the first convolution's stride; its kernel is 2 * _S1
assert CONVS[0][1] == 2 * _S1, "the first layer is computed as four kernels of its stride"


def _patches(h: np.ndarray, k: int, s: int) -> np.ndarray:
    """(C*k*k, out*out) columns of k x k patches at stride s of a (C, H, H) array."""
    c, n, _ = h.shape
    out = (n - k) // s + 1
    cs, rs, ws = h.strides
    return as_strided(h, (c, k, k, out, out), (cs, rs, ws, rs * s, ws * s)).reshape(c * k * k, -1)


class GreedyQ:
    """Q-values of one uint8 stack (4, 80, 80) from a QNetwork's parameters, by their
    state_dict names (``proto.architecture.parameter_shapes``)."""

    def __init__(self, p: dict[str, np.ndarray]) -> None:
        dueling = "value.weight" in p
        w1 = p["features.0.weight"] / 255.0  # the input's scaling, folded in
        out1, _, k1, _ = w1.shape
        # An 8x8 kernel at stride 4 is the sum of four 4x4 kernels, each applied to the
        # non-overlapping 4x4 blocks of the frame at a block offset (di, dj): one product
        # of (4 * 32, 64) by (64, 400) blocks, no patch matrix.
        self._w1 = np.ascontiguousarray(
            w1.reshape(out1, STACK, 2, _S1, 2, _S1).transpose(2, 4, 0, 1, 3, 5)
            .reshape(4 * out1, STACK * _S1 * _S1))
        self._b1 = p["features.0.bias"][:, None, None]
        self._w2, self._b2 = p["features.2.weight"], p["features.2.bias"][:, None]
        self._k2, self._s2 = self._w2.shape[-1], CONVS[1][2]
        self._w2 = self._w2.reshape(self._w2.shape[0], -1)
        self._w3, self._b3 = p["features.4.weight"], p["features.4.bias"][:, None]
        self._k3 = self._w3.shape[-1]
        self._w3 = self._w3.reshape(self._w3.shape[0], -1)
        self._wd = np.ascontiguousarray(p[f"{DENSE}.weight"].T)
        self._bd = p[f"{DENSE}.bias"]
        self._wh, self._bh = np.ascontiguousarray(p["head.weight"].T), p["head.bias"]
        self._wv = np.ascontiguousarray(p["value.weight"].T) if dueling else None
        self._bv = p["value.bias"] if dueling else None

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        nb = FRAME_H // _S1
        blocks = (obs.reshape(STACK, nb, _S1, FRAME_W // _S1, _S1).transpose(0, 2, 4, 1, 3)
                  .reshape(STACK * _S1 * _S1, -1))
        # Most blocks are empty (the frames are ink on blank): only the others are multiplied.
        inked = np.flatnonzero(blocks.any(axis=0))
        z = np.zeros((self._w1.shape[0], blocks.shape[1]), np.float32)
        z[:, inked] = self._w1 @ blocks[:, inked].astype(np.float32)
        z = z.reshape(2, 2, -1, nb, FRAME_W // _S1)
        h = z[0, 0, :, :-1, :-1] + z[0, 1, :, :-1, 1:] + z[1, 0, :, 1:, :-1] + z[1, 1, :, 1:, 1:]
        h += self._b1
        np.maximum(h, 0, out=h)
        h = self._w2 @ _patches(h, self._k2, self._s2) + self._b2
        np.maximum(h, 0, out=h)
        side = int(round(h.shape[1] ** 0.5))
        h = self._w3 @ _patches(h.reshape(-1, side, side), self._k3, CONVS[2][2]) + self._b3
        np.maximum(h, 0, out=h)
        h = h.reshape(-1) @ self._wd + self._bd
        np.maximum(h, 0, out=h)
        q = h @ self._wh + self._bh
        if self._wv is not None:
            q = h @ self._wv + self._bv + q - q.mean()
        return q

    def __call__(self, obs: np.ndarray) -> int:
        return int(self.q_values(obs).argmax())
