"""The recorded game as an actor's env: the recording's frames in order, its episodes'
ends, the Gymnasium API, the pace."""
import time

import numpy as np
import pytest

from bench import game_frames
from bench.recorded_game import RecordedGame


@pytest.fixture(scope="module")
def arrays():
    return game_frames.load()


def test_an_episode_plays_the_recording_from_its_reset_frame_to_its_end(arrays):
    env = RecordedGame(rate=0, arrays=arrays)
    obs, info = env.reset(seed=3)
    episode = env._episode
    frames = arrays["frames"]
    assert obs.shape == (4, 80, 80) and obs.dtype == np.uint8
    assert (obs == frames[episode.start]).all() and info["steps"] == 0
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(steps % 3)
        steps += 1
        done = terminated or truncated
        assert (obs[-1] == frames[episode.start + steps]).all()
        assert (obs[-2] == frames[episode.start + steps - 1]).all()
    assert steps == episode.stop - episode.start - 1 and info["steps"] == steps
    assert terminated == bool(arrays["terminals"][episode.stop - 1]) and terminated != truncated
    assert reward == arrays["rewards"][episode.stop - 1]


def test_the_seed_picks_the_episode_and_a_cap_truncates(arrays):
    env = RecordedGame(rate=0, arrays=arrays, max_steps=5)
    picks = {env.reset(seed=s) and env._episode.start for s in range(40)}
    assert len(picks) == len(game_frames.episodes(arrays["first"])), "every episode is played"
    env.reset(seed=1)
    results = [env.step(0) for _ in range(5)]
    assert [r[3] for r in results] == [False] * 4 + [True]
    with pytest.raises(ValueError):
        env.step(3)


def test_it_keeps_the_pace_it_is_given(arrays):
    env = RecordedGame(rate=200, arrays=arrays)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(40):
        env.step(0)
    assert 0.18 < time.perf_counter() - start < 0.6
