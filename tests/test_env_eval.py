"""``dino eval`` on the real game, with a checkpoint as the policy."""
import json

import pytest
import torch

from actor.browser import BrowserMissing, check_installed
from cli.main import main as dino
from proto.messages import encode
from proto.network import QNetwork, to_weights

try:
    check_installed()
except BrowserMissing as exc:
    pytest.skip(str(exc), allow_module_level=True)


def main(argv: list[str]) -> int:
    """``dino eval ARGV``."""
    return dino(["eval", *argv])


def _summary(capsys) -> tuple[dict, str]:
    out = capsys.readouterr().out
    return json.loads(out.strip().splitlines()[-1]), out


def test_scripted_with_a_gif(tmp_path, capsys):
    gif = tmp_path / "episode.gif"
    rc = main(["--policy", "scripted", "--episodes", "2", "--seed", "3", "--max-steps", "60",
               "--n-actions", "3", "--record", str(gif), "--record-episode", "1", "--no-progress"])
    s, out = _summary(capsys)
    assert rc == 0
    assert s["episodes"] == 2 and s["scores"] == [s["score_max"]] * 2  # both capped, no crash
    assert s["lengths"] == [60, 60] and s["truncated"] == 2 and s["n_actions"] == 3
    assert "score mean" in out and "std" in out and "max" in out
    assert gif.read_bytes()[:6] == b"GIF89a"


@pytest.mark.parametrize("dueling", [False, True])
def test_a_checkpoint_plays_greedily(tmp_path, capsys, dueling):
    net = QNetwork(2, dueling=dueling)
    payload = encode(to_weights(net, 1))
    if dueling:  # a folder holding weights.msgpack, written as an MP4
        (tmp_path / "weights.msgpack").write_bytes(payload)
        spec, extra = str(tmp_path), ["--record", str(tmp_path / "episode.mp4")]
    else:  # the Weights file itself
        (tmp_path / "w.msgpack").write_bytes(payload)
        spec, extra = str(tmp_path / "w.msgpack"), []
    rc = main(["--policy", spec, "--episodes", "1", "--seed", "1", "--max-steps", "40",
               "--no-progress", *extra])
    s, out = _summary(capsys)
    assert rc == 0 and s["episodes"] == 1 and 1 <= s["lengths"][0] <= 40
    assert s["n_actions"] == 2 and "(v1)" in out
    if dueling:
        assert (tmp_path / "episode.mp4").stat().st_size > 1000


def test_bad_input_gets_one_line(tmp_path, capsys):
    assert main(["--policy", str(tmp_path / "nothing"), "--episodes", "1"]) == 2
    assert "scripted" in capsys.readouterr().err
    assert main(["--policy", "random", "--record", str(tmp_path / "x.avi")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err


@pytest.mark.slow
def test_episode_i_is_seed_plus_i_whichever_browser_plays_it(tmp_path, capsys):
    """Two browsers play the same episodes as one; any episode plays again alone."""
    torch.manual_seed(5)
    (tmp_path / "w.msgpack").write_bytes(encode(to_weights(QNetwork(2), 1)))
    common = ["--policy", str(tmp_path / "w.msgpack"), "--max-steps", "300", "--no-progress"]
    played = {}
    for workers, seed, episodes in ((1, 40, 3), (2, 40, 3), (1, 42, 1)):
        assert main([*common, "--workers", str(workers), "--seed", str(seed),
                     "--episodes", str(episodes)]) == 0
        s, _ = _summary(capsys)
        played[workers, seed] = list(zip(s["scores"], s["lengths"]))
        assert s["workers"] == workers
    assert played[2, 40] == played[1, 40]
    assert played[1, 42] == played[1, 40][2:]
