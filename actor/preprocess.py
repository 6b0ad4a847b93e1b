"""From the game's canvas to the network's input: crop, resize, stack (OpenCV).

The canvas is 600x150. The network sees the play area: columns 40..600 (left of column
40 lies only what the dino has already passed) and rows 0..140 (below lies only the
ground's texture), the score blanked. That area, padded with 20 empty rows below to
560x160, shrinks by exactly 7x2 with area interpolation: each of the 80x80 pixels is
the mean of one 7x2 block, so thin obstacles stay visible, and OpenCV takes its fast
integer-factor path (about 4x faster than the 7.5x1.75 of the whole canvas).
"""
from __future__ import annotations

import cv2
import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK

CANVAS_H, CANVAS_W = 150, 600
PLAY_X, PLAY_Y, PLAY_W, PLAY_H = 40, 0, 560, 140
PLAY_REGION = (PLAY_X, PLAY_Y, PLAY_W, PLAY_H)
"""The rectangle (x, y, w, h) of the canvas that the network sees."""
PLAY_ROWS = PLAY_Y + PLAY_H  # canvas rows from here down are cut
PADDED_H = 2 * FRAME_H  # the play area is padded to this many rows: a 7x2 shrink
SCORE_BOX = (25, 420)  # canvas rows above 25 and columns from 420 hold the score digits


def preprocess(picture: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """A picture of the canvas's alpha channel -> an (80, 80) uint8 frame.

    ``picture`` is a (h, w) uint8 region of the canvas whose top-left corner is at
    canvas coordinates ``origin`` (x, y); it must hold the play area (the whole canvas
    by default). Crops to the play area, blanks the score (it changes every step and
    says nothing about what to do), pads and shrinks with area interpolation.
    """
    x0, y0 = PLAY_X - origin[0], PLAY_Y - origin[1]
    if x0 < 0 or y0 < 0 or picture.shape[0] < y0 + PLAY_H or picture.shape[1] < x0 + PLAY_W:
        raise ValueError(f"a {picture.shape} picture at {origin} does not hold the play area "
                         f"{PLAY_REGION}")
    padded = np.zeros((PADDED_H, PLAY_W), np.uint8)
    padded[:PLAY_H] = picture[y0:y0 + PLAY_H, x0:x0 + PLAY_W]
    padded[:SCORE_BOX[0] - PLAY_Y, SCORE_BOX[1] - PLAY_X:] = 0
    return cv2.resize(padded, (FRAME_W, FRAME_H), interpolation=cv2.INTER_AREA)


class FrameStack:
    """The last STACK frames, oldest first; a reset fills it with the first frame."""

    def __init__(self) -> None:
        self._frames = np.zeros((STACK, FRAME_H, FRAME_W), np.uint8)

    def reset(self, frame: np.ndarray) -> np.ndarray:
        self._frames[:] = frame
        return self._frames.copy()

    def push(self, frame: np.ndarray) -> np.ndarray:
        self._frames[:-1] = self._frames[1:]
        self._frames[-1] = frame
        return self._frames.copy()
