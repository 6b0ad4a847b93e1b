"""Evaluation while training: the learner's schedule of rounds and its best weights, and
an actor's round of greedy episodes with frozen weights in the real game."""
import json
import threading

import numpy as np
import pytest

from actor.env import ChromeDinoEnv
from actor.eval_rounds import EvalRounds
from actor.service import EpsilonGreedy
from learner import checkpoint
from learner.evaluations import FIELDS, Evaluations
from learner.settings import LearnerSettings
from proto.messages import EvalRequest, Evaluation, Weights, decode, encode
from proto.network import QNetwork, to_weights


def _schedule(tmp_path, carried=None, **settings):
    ev = Evaluations(LearnerSettings(eval_interval_s=10, eval_episodes=3, eval_max_steps=100,
                                     eval_timeout_s=60, **settings), tmp_path, carried)
    sent = []
    ev._send = sent.append
    return ev, sent


def _answer(request: EvalRequest, scores, lengths, version=None) -> Evaluation:
    return Evaluation(request.actor, request.round, version or request.weights_version,
                      request.seed, request.max_steps, np.array(scores), np.array(lengths))


def _payload(version: int) -> bytes:
    return encode(to_weights(QNetwork(3, dueling=True), version))


def test_a_round_is_asked_of_the_first_live_actor_on_the_schedule(tmp_path):
    ev, sent = _schedule(tmp_path)
    start = ev._next - 10
    assert ev.tick(start + 1, {"b", "a"}, 5, _payload) is None and not sent  # not yet due
    assert ev.tick(start + 10, set(), 5, _payload) is None and not sent  # nobody to ask
    ev.tick(start + 11, {"b", "a"}, 5, _payload)
    assert sent == [EvalRequest("a", 1, 5, 2000, 3, 100)]
    ev.tick(start + 12, {"b", "a"}, 6, _payload)
    assert len(sent) == 1, "one round at a time"


def test_the_best_round_is_kept_and_a_tie_goes_to_the_newer_weights(tmp_path):
    ev, sent = _schedule(tmp_path)
    now = ev._next
    ev.tick(now, {"a"}, 5, _payload)
    ev.on_result(_answer(sent[-1], [100, 200, 300], [100, 50, 100]))
    figures = ev.tick(now + 1, {"a"}, 7, _payload)
    assert figures["best"] and figures["eval_score_mean"] == 200.0
    assert figures["eval_at_cap"] == 2 and figures["eval_score_min"] == 100
    best = tmp_path / "best"
    assert decode((best / "weights.msgpack").read_bytes(), Weights).version == 5
    assert json.loads((best / "evaluation.json").read_text())["eval_round"] == 1
    # The next round is asked eval_interval_s after the answer, not before.
    assert ev.tick(now + 5, {"a"}, 7, _payload) is None and len(sent) == 1
    ev.tick(now + 12, {"a"}, 7, _payload)
    ev.on_result(_answer(sent[-1], [10, 20, 30], [10, 20, 30]))
    assert ev.tick(now + 13, {"a"}, 8, _payload)["best"] is False
    assert decode((best / "weights.msgpack").read_bytes(), Weights).version == 5
    ev.tick(now + 30, {"a"}, 9, _payload)
    ev.on_result(_answer(sent[-1], [200, 200, 200], [100, 100, 100]))
    assert ev.tick(now + 31, {"a"}, 9, _payload)["best"] is True
    assert decode((best / "weights.msgpack").read_bytes(), Weights).version == 9
    counters = ev.counters()
    assert set(FIELDS) <= counters.keys()
    assert counters["eval_round"] == 3 and counters["eval_best_round"] == 3
    assert counters["eval_best_weights_version"] == 9 and counters["eval_rounds_asked"] == 3


def test_a_round_whose_actor_leaves_or_never_answers_is_given_up_and_a_late_answer_ignored(tmp_path):
    ev, sent = _schedule(tmp_path)
    now = ev._next
    ev.tick(now, {"a", "b"}, 5, _payload)
    lost = sent[-1]
    ev.tick(now + 1, {"b"}, 5, _payload)  # a left: given up, and b is asked at once
    assert ev.abandoned == 1 and sent[-1].actor == "b" and sent[-1].round == 2
    ev.on_result(_answer(lost, [999] * 3, [100] * 3))
    assert ev.tick(now + 2, {"b"}, 5, _payload) is None, "an answer to a round given up"
    ev.tick(now + 2 + 61, {"b"}, 5, _payload)  # b never answers
    assert ev.abandoned == 2 and sent[-1].round == 3
    assert ev.counters()["eval_round"] is None and ev.best is None


def test_a_round_keeps_the_weights_it_played_however_many_versions_came_since(tmp_path):
    """The broadcaster holds a few recent versions only (``recent``): the round's are held
    from its asking, the one it asked for and the next ones (an actor that had not got it
    plays a newer one); a version held by neither is not kept."""
    def recent(now_version):
        return lambda v: _payload(v) if now_version - 4 < v <= now_version else None

    ev, sent = _schedule(tmp_path)
    now = ev._next
    ev.tick(now, {"a"}, 5, recent(5))
    for version in range(6, 40):  # a long round: 34 versions published while it plays
        ev.tick(now + 1, {"a"}, version, recent(version))
    ev.on_result(_answer(sent[-1], [50] * 3, [100] * 3, version=6))
    assert ev.tick(now + 2, {"a"}, 40, recent(40))["best"] is True
    assert decode((tmp_path / "best" / "weights.msgpack").read_bytes(), Weights).version == 6
    ev.tick(ev._next, {"a"}, 41, recent(41))
    for version in range(42, 60):
        ev.tick(ev._next + 1, {"a"}, version, recent(version))
    ev.on_result(_answer(sent[-1], [90] * 3, [100] * 3, version=50))  # never held for it
    assert ev.tick(ev._next + 2, {"a"}, 60, recent(60))["best"] is False
    assert decode((tmp_path / "best" / "weights.msgpack").read_bytes(), Weights).version == 6


def test_a_resumed_run_counts_its_rounds_on_and_keeps_its_best(tmp_path):
    ev, sent = _schedule(tmp_path)
    ev.tick(ev._next, {"a"}, 5, _payload)
    ev.on_result(_answer(sent[-1], [70] * 3, [100] * 3))
    ev.tick(ev._next, {"a"}, 5, _payload)
    resumed, sent = _schedule(tmp_path, ev.carried())
    assert resumed.best["eval_score_mean"] == 70.0 and resumed.round == 1
    resumed.tick(resumed._next, {"a"}, 6, _payload)
    assert sent[-1].round == 2
    afresh, _ = _schedule(tmp_path, None)
    assert afresh.best is None, "a new run under an old name starts its own best"


def test_an_actor_takes_each_round_once_and_the_newest():
    rounds = EvalRounds()
    rounds.offer(EvalRequest("a", 2, 1, 2000, 1, 10))
    rounds.offer(EvalRequest("a", 1, 1, 2000, 1, 10))
    assert rounds.take().round == 2 and rounds.take() is None
    rounds.offer(EvalRequest("a", 2, 1, 2000, 1, 10))  # the same round again
    assert rounds.take() is None


class _Chunks:
    def __init__(self, policy) -> None:
        self.policy, self.steps, self.versions = policy, [], set()

    def add(self, frame, first, action, reward, terminal, epsilon) -> None:
        self.steps.append((first, epsilon))
        self.versions.add(self.policy.version)

    def flush(self) -> None:
        pass


@pytest.mark.slow
def test_an_actor_plays_a_round_greedily_in_the_game_with_frozen_weights():
    rng = np.random.default_rng(0)
    policy = EpsilonGreedy(3, epsilon=1.0, rng=rng, dueling=True)
    policy.offer(to_weights(QNetwork(3, dueling=True), 4))
    policy.refresh()
    rounds, chunks = EvalRounds(), _Chunks(policy)
    env = ChromeDinoEnv(n_actions=3, max_steps=None)
    stop = threading.Event()
    try:
        # Weights of a newer version are waiting: the round plays v4 to its end all the same.
        policy.offer(to_weights(QNetwork(3, dueling=True), 5))
        request = EvalRequest("a", 1, 4, 2000, 2, 25)
        result = rounds.play(request, env, policy, chunks, stop)
        again = rounds.play(request, env, policy, _Chunks(policy), stop)
    finally:
        env.close()
    assert result.policy_version == 4 and chunks.versions == {4}
    assert len(result.scores) == 2 and all(1 <= n <= 25 for n in result.lengths)
    assert rounds.steps == 2 * int(result.lengths.sum())
    assert all(eps == 0.0 for _, eps in chunks.steps), "greedy"
    assert sum(first for first, _ in chunks.steps) == 2, "one reset frame per episode"
    assert env.max_steps is None, "the training cap comes back after the round"
    # The same seeds and weights play the same episodes.
    assert again.scores.tolist() == result.scores.tolist()
    assert again.lengths.tolist() == result.lengths.tolist()
