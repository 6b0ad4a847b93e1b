"""From the game's canvas to the network's input: crop, resize, stack (OpenCV)."""
from __future__ import annotations

import cv2
import numpy as np

from proto.messages import FRAME_H, FRAME_W, STACK

PLAY_ROWS = 140  # below row 140 there is only the ground's texture
SCORE_BOX = (25, 420)  # rows above 25 and columns from 420 hold the score digits


def preprocess(canvas: np.ndarray) -> np.ndarray:
    """A (H, W) uint8 canvas picture -> an (80, 80) uint8 frame.

    Crops to the play area, blanks the score (it changes every step and says nothing
    about what to do), and shrinks with area interpolation so thin obstacles stay visible.
    """
    play = canvas[:PLAY_ROWS].copy()
    play[: SCORE_BOX[0], SCORE_BOX[1]:] = 0
    return cv2.resize(play, (FRAME_W, FRAME_H), interpolation=cv2.INTER_AREA)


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
