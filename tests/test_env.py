"""The environment on the browser's own game: API, normal game, determinism, clocks,
transports and recovery. Browsers are few and shared within this module."""
import hashlib
import os
import signal
import time

import gymnasium
import numpy as np
import psutil
import pytest
from gymnasium.utils.env_checker import check_env

import actor  # noqa: F401 - registers ChromeDino-v0
import actor.browser
from actor.browser import BrowserMissing, check_installed
from actor.env import ChromeDinoEnv
from actor.policies import ScriptedPolicy

try:
    check_installed()
except BrowserMissing as exc:
    pytest.skip(str(exc), allow_module_level=True)


@pytest.fixture(scope="module")
def env():
    """One stepped browser with three actions, shared by the tests of this module."""
    e = gymnasium.make("ChromeDino-v0", n_actions=3)
    yield e.unwrapped
    e.close()


def _actions(n: int, seed: int = 7) -> list[int]:
    rng = np.random.default_rng(seed)
    return [int(a) for a in rng.choice(3, size=n, p=[0.85, 0.1, 0.05])]


def _play(env, seed: int, actions: list[int]) -> tuple[str, list[int]]:
    """A hash of every observation over ``actions``, resetting on each crash."""
    h = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    h.update(obs.tobytes())
    scores = []
    for a in actions:
        obs, _, terminated, truncated, info = env.step(a)
        h.update(obs.tobytes())
        if terminated or truncated:
            scores.append(info["score"])
            obs, _ = env.reset()
            h.update(obs.tobytes())
    return h.hexdigest(), scores


def test_registered_with_the_default_spaces():
    e = gymnasium.make("ChromeDino-v0")  # builds no browser until it is used
    try:
        assert e.observation_space == gymnasium.spaces.Box(0, 255, (4, 80, 80), np.uint8)
        assert e.action_space == gymnasium.spaces.Discrete(2)
        assert e.unwrapped.frame_skip == 4 and e.unwrapped.clock == "stepped"
    finally:
        e.close()


def test_passes_the_gymnasium_checker(env):
    check_env(env, skip_render_check=True)
    assert env.action_space == gymnasium.spaces.Discrete(3)


def test_info_and_truncation_cap(env):
    env.max_steps = 20
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (4, 80, 80) and obs.dtype == np.uint8
        assert info["score"] == 0 and info["steps"] == 0 and info["frame"] == 0
        for i in range(20):
            obs, reward, terminated, truncated, info = env.step(0)
            assert not terminated and reward == pytest.approx(0.1)
            assert truncated == (i == 19)
        assert info["steps"] == 20 and info["frame"] == 80  # K = 4 game frames per step
        assert info["speed"] > 6 and info["distance"] > 0 and info["score"] >= 1
        assert set(info["trex"]) >= {"x", "y", "jumping", "ducking"}
    finally:
        env.max_steps = None


def test_a_real_crash_ends_the_episode_with_minus_one(env):
    """Doing nothing runs into the first cactus: reward -1, terminated, and what it hit."""
    env.reset(seed=3)
    for _ in range(2000):
        obs, reward, terminated, truncated, info = env.step(0)
        if terminated:
            break
        assert reward == pytest.approx(0.1) and not truncated
    assert terminated and not truncated and reward == -1.0
    assert info["crashed_into"].startswith(("cactus", "pterodactyl"))
    assert info["steps"] > 10


def test_actions_jump_duck_and_speed_drop(env):
    env.reset(seed=2)
    _, _, _, _, info = env.step(2)
    assert info["trex"]["ducking"] and not info["trex"]["jumping"]
    _, _, _, _, info = env.step(1)
    assert info["trex"]["jumping"] and not info["trex"]["ducking"]
    _, _, _, _, info = env.step(0)
    y_before = info["trex"]["y"]
    _, _, _, _, info = env.step(2)
    assert info["trex"]["speed_drop"] and info["trex"]["y"] > y_before - 1


def test_the_normal_game(env):
    cfg = env.browser.game_config
    assert cfg["config"]["speed"] == 6 and cfg["config"]["maxSpeed"] == 13
    assert cfg["config"]["acceleration"] == 0.001
    assert cfg["hasSlowdown"] is False and cfg["hasAudioCues"] is False
    assert cfg["isDarkMode"] is False
    assert "pterodactyl" in cfg["obstacleTypes"]
    # Played well for 1,000 steps: speed rises past 8.5, pterodactyls come, night falls.
    policy = ScriptedPolicy(3)
    obs, info = env.reset(seed=3)
    kinds, nights, speeds = set(), 0, []
    for _ in range(1000):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        kinds.update(o["type"] for o in info["obstacles"])
        nights += info["night"]
        speeds.append(info["speed"])
        assert not terminated, f"the scripted policy crashed at score {info['score']}"
    assert speeds[-1] > 8.5 and all(b >= a for a, b in zip(speeds, speeds[1:]))
    assert speeds[-1] == pytest.approx(6 + 0.001 * info["frame"], abs=0.01)  # one update loop
    assert {"cactusSmall", "cactusLarge", "pterodactyl"} <= kinds
    assert nights > 0 and info["score"] > 700
    cfg = env.browser._eval("__dino.config()")  # still the normal game after play
    assert cfg["hasSlowdown"] is False and cfg["config"]["speed"] == 6


@pytest.mark.slow
def test_deterministic_across_resets_and_browsers(env):
    actions = _actions(300)
    first, scores = _play(env, 11, actions)
    again, scores_again = _play(env, 11, actions)
    assert len(scores) >= 2, "the sequence should cross episode boundaries"
    assert (again, scores_again) == (first, scores)
    # A second browser, capturing the whole canvas (for rendering) instead of the play area.
    other = ChromeDinoEnv(n_actions=3, render_mode="rgb_array")
    try:
        assert _play(other, 11, actions) == (first, scores)
        assert other.render().shape == (150, 600, 3)
    finally:
        other.close()
    different, _ = _play(env, 12, actions)
    assert different != first


def test_selenium_transport_gives_the_same_game(env):
    actions = _actions(40, seed=3)
    expected = _play(env, 5, actions)
    plain = ChromeDinoEnv(n_actions=3, transport="selenium")
    try:
        assert _play(plain, 5, actions) == expected
    finally:
        plain.close()


def test_realtime_clock_runs_at_the_games_own_pace():
    rt = ChromeDinoEnv(clock="realtime")
    try:
        obs, info = rt.reset(seed=1)
        start, steps = time.monotonic(), 0
        while time.monotonic() - start < 1.5:
            obs, _, terminated, truncated, info = rt.step(0)
            steps += 1
            assert not truncated
            if terminated:
                break
        elapsed = time.monotonic() - start
        # Game frames per frame of a 60 Hz wall clock: never ahead of real time (a virtual
        # clock would be), and not stalled even when the machine is loaded.
        pace = info["frame"] / (elapsed * 60)
        assert 0.08 < pace < 1.15, f"the game ran at {pace:.2f} x real time"
        assert steps > info["frame"] / 10, "the agent polls faster than every 10 frames"
        assert info["speed"] > 6
    finally:
        rt.close()


def _profile_processes(browser) -> list[psutil.Process]:
    mark = f"--user-data-dir={browser._profile}"
    found = []
    for p in psutil.process_iter(["cmdline", "status"]):
        if mark in (p.info["cmdline"] or []) and p.info["status"] != psutil.STATUS_ZOMBIE:
            found.append(p)
    return found


@pytest.mark.parametrize("victim", ["chromium", "chromedriver"])
def test_recovers_when_the_browser_dies_mid_episode(victim):
    e = ChromeDinoEnv()
    try:
        e.reset(seed=1)
        for _ in range(10):
            e.step(0)
        old = e.browser
        pid = old.browser_pid() if victim == "chromium" else old.driver_pid()
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        # The death shows at the next step, or (chromedriver, whose threads take a moment
        # to go) at one of the next few: those steps still play, the browser is alive.
        deadline = time.monotonic() + 10
        steps = 10
        while True:
            obs, reward, terminated, truncated, info = e.step(0)
            steps += 1
            if info.get("browser_restarted") or time.monotonic() > deadline:
                break
            assert not truncated and victim == "chromedriver"
            time.sleep(0.02)
        assert truncated and not terminated and info["browser_restarted"]
        assert info["steps"] == steps and obs.shape == (4, 80, 80)
        assert e.browser is not old and e.browser_restarts == 1
        deadline = time.monotonic() + 10
        while _profile_processes(old) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _profile_processes(old), "the dead browser's processes are all gone"
        obs, info = e.reset(seed=1)
        obs, _, terminated, truncated, info = e.step(1)
        assert not truncated and "browser_restarted" not in info and info["steps"] == 1
    finally:
        e.close()


def test_missing_chromium_names_the_install_command(monkeypatch):
    monkeypatch.setattr(actor.browser, "CHROMIUM", "/nonexistent/chromium")
    e = ChromeDinoEnv()
    with pytest.raises(BrowserMissing, match="apt-get install -y chromium chromium-driver"):
        e.reset(seed=0)
    e.close()
