"""The baseline policies on hand-made game states (no browser)."""
import numpy as np

from actor.policies import (DUCK, JUMP, NOOP, AlwaysJumpPolicy, RandomPolicy, ScriptedPolicy,
                            make_policy)

OBS = np.zeros((4, 80, 80), np.uint8)


def _info(*obstacles, speed=6.0, jumping=False, x=50, width=44):
    return {"speed": speed, "trex": {"x": x, "y": 93, "jumping": jumping, "ducking": False,
                                     "speed_drop": False, "width": width},
            "obstacles": [{"type": t, "x": ox, "y": oy, "width": w, "height": 35,
                           "speed_offset": so} for t, ox, oy, w, so in obstacles]}


def cactus(x, width=17):
    return ("cactusSmall", x, 105, width, 0)


def bird(x, y, offset=0.8):
    return ("pterodactyl", x, y, 46, offset)


def test_scripted_jumps_when_the_obstacle_is_close_for_its_speed():
    p = ScriptedPolicy(3, lead=26)
    # jump once the far edge is less than 26 * 6 = 156 px ahead of the back edge (x 50)
    assert p(OBS, _info(cactus(200))) == NOOP  # 167 px
    assert p(OBS, _info(cactus(180))) == JUMP  # 147 px
    # at twice the speed, twice the distance
    assert p(OBS, _info(cactus(330), speed=12)) == JUMP
    assert p(OBS, _info()) == NOOP
    assert p(OBS, {}) == NOOP  # no state yet


def test_scripted_ignores_passed_obstacles_and_high_birds_ducks_mid_ones():
    p3, p2 = ScriptedPolicy(3), ScriptedPolicy(2)
    assert p3(OBS, _info(cactus(10))) == NOOP  # behind the dino
    assert p3(OBS, _info(bird(120, 50))) == NOOP  # flies over a standing dino
    assert p3(OBS, _info(bird(150, 100))) == JUMP  # low: jump
    assert p3(OBS, _info(bird(100, 75))) == DUCK  # mid: duck under it
    assert p3(OBS, _info(bird(300, 75))) == NOOP  # not yet
    assert p2(OBS, _info(bird(150, 75))) == JUMP  # no duck with two actions: jump


def test_scripted_speed_drops_once_the_obstacle_is_behind():
    p3, p2 = ScriptedPolicy(3), ScriptedPolicy(2)
    assert p3(OBS, _info(cactus(120), jumping=True)) == NOOP  # still clearing it
    assert p3(OBS, _info(cactus(20), jumping=True)) == DUCK  # passed: come down
    assert p3(OBS, _info(cactus(20), cactus(500), jumping=True)) == DUCK
    assert p2(OBS, _info(cactus(20), jumping=True)) == NOOP


def test_random_and_always_jump():
    r = RandomPolicy(3, seed=1)
    actions = {r(OBS, {}) for _ in range(200)}
    assert actions == {0, 1, 2}
    assert RandomPolicy(2, seed=5)(OBS, {}) == RandomPolicy(2, seed=5)(OBS, {})
    assert AlwaysJumpPolicy()(OBS, {}) == JUMP


def test_make_policy_names_the_choices(tmp_path):
    assert isinstance(make_policy("scripted", 2), ScriptedPolicy)
    try:
        make_policy(str(tmp_path / "missing"), 2)
    except FileNotFoundError as exc:
        assert "scripted" in str(exc) and "weights.msgpack" in str(exc)
    else:
        raise AssertionError("a missing checkpoint must fail")
