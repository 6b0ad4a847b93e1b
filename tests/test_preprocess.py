import numpy as np
import pytest

from actor.browser import unpack_frame
from actor.preprocess import PLAY_REGION, PLAY_ROWS, PLAY_X, FrameStack, preprocess


def _canvas() -> np.ndarray:
    return np.zeros((150, 600), np.uint8)


def test_shape_and_dtype():
    frame = preprocess(_canvas())
    assert frame.shape == (80, 80)
    assert frame.dtype == np.uint8


def test_known_block_maps_to_expected_pixels():
    # The play area starts at canvas column 40; each output pixel is a 7x2 block of it.
    # Canvas columns 110..180 are play columns 70..140 -> output columns 10..19, and
    # canvas rows 20..60 -> output rows 10..29, exactly.
    canvas = _canvas()
    canvas[20:60, 110:180] = 255
    frame = preprocess(canvas)
    expected = np.zeros((80, 80), np.uint8)
    expected[10:30, 10:20] = 255
    np.testing.assert_array_equal(frame, expected)


def test_partly_covered_pixel_is_the_block_mean():
    canvas = _canvas()
    canvas[20:60, 110:114] = 255  # 4 of the 7 columns of output column 10
    canvas[61, 117:124] = 255  # 1 of the 2 rows of output row 30, all 7 columns
    frame = preprocess(canvas)
    assert frame[15, 10] == round(255 * 4 / 7)
    assert frame[15, 11] == 0
    assert frame[30, 11] == round(255 / 2)


def test_score_ground_texture_and_what_lies_behind_are_cut():
    canvas = _canvas()
    canvas[5:20, 530:595] = 255  # the score digits
    canvas[PLAY_ROWS:, :] = 255  # below the play area
    canvas[:, :PLAY_X] = 255  # behind the dino
    assert preprocess(canvas).max() == 0


def test_bottom_rows_are_padding():
    frame = preprocess(np.full((150, 600), 255, np.uint8))
    assert (frame[13:70] == 255).all()  # rows 0..25 hold the blanked score box
    assert (frame[70:] == 0).all()


def test_a_region_at_its_origin_gives_the_same_frame():
    rng = np.random.default_rng(0)
    canvas = (rng.random((150, 600)) < 0.1).astype(np.uint8) * 255
    x, y, w, h = PLAY_REGION
    np.testing.assert_array_equal(preprocess(canvas[y:y + h, x:x + w], origin=(x, y)),
                                  preprocess(canvas))
    with pytest.raises(ValueError):
        preprocess(canvas[:, 50:], origin=(50, 0))


@pytest.mark.parametrize("sparse", [False, True])
def test_frame_encodings_unpack_to_the_picture(sparse):
    import base64
    rng = np.random.default_rng(1)
    picture = (rng.random((140, 560)) < 0.02).astype(np.uint8) * 255
    packed = np.packbits(picture > 0)
    if sparse:
        index = np.flatnonzero(packed).astype("<u2")
        encoded = ("s" + base64.b64encode(index.tobytes()).decode() + ","
                   + base64.b64encode(packed[index].tobytes()).decode())
    else:
        encoded = "b" + base64.b64encode(packed.tobytes()).decode()
    np.testing.assert_array_equal(unpack_frame(encoded, 140, 560), picture)


def test_stack_resets_and_shifts():
    stack = FrameStack()
    a, b = np.full((80, 80), 1, np.uint8), np.full((80, 80), 2, np.uint8)
    s0 = stack.reset(a)
    assert s0.shape == (4, 80, 80) and (s0 == 1).all()
    s1 = stack.push(b)
    assert [int(f[0, 0]) for f in s1] == [1, 1, 1, 2]
    assert (s0 == 1).all(), "returned stacks are copies"
