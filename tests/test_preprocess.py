import numpy as np

from actor.preprocess import PLAY_ROWS, FrameStack, preprocess


def _canvas() -> np.ndarray:
    return np.zeros((150, 600), np.uint8)


def test_shape_and_dtype():
    frame = preprocess(_canvas())
    assert frame.shape == (80, 80)
    assert frame.dtype == np.uint8


def test_known_block_maps_to_expected_pixels():
    # 600 columns -> 80 (7.5 each), 140 play rows -> 80 (1.75 each): this block covers
    # output columns 10..19 and rows 20..39 exactly.
    canvas = _canvas()
    canvas[35:70, 75:150] = 255
    frame = preprocess(canvas)
    expected = np.zeros((80, 80), np.uint8)
    expected[20:40, 10:20] = 255
    np.testing.assert_array_equal(frame, expected)


def test_half_covered_pixel_is_averaged():
    canvas = _canvas()
    canvas[35:70, 75:79] = 255  # 3.75 px over... rows full, columns: 4 of 7.5 source px
    frame = preprocess(canvas)
    assert 0 < frame[25, 10] < 255
    assert frame[25, 11] == 0


def test_score_and_ground_texture_are_cut():
    canvas = _canvas()
    canvas[5:20, 530:595] = 255  # the score digits
    canvas[PLAY_ROWS:, :] = 255  # below the play area
    assert preprocess(canvas).max() == 0


def test_stack_resets_and_shifts():
    stack = FrameStack()
    a, b = np.full((80, 80), 1, np.uint8), np.full((80, 80), 2, np.uint8)
    s0 = stack.reset(a)
    assert s0.shape == (4, 80, 80) and (s0 == 1).all()
    s1 = stack.push(b)
    assert [int(f[0, 0]) for f in s1] == [1, 1, 1, 2]
    assert (s0 == 1).all(), "returned stacks are copies"
