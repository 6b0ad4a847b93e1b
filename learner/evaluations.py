"""Evaluation while training, at the learner: on a wall-time schedule it asks one live
actor for greedy episodes on fixed seeds with the newest weights, and keeps the weights
of the best round as ``runs/<run>/best/`` (Stable-Baselines3's ``best_model``).

The episodes are an actor's own (``actor/eval_rounds.py``): on two cores a separate
evaluator would take a core from the fleet, while an actor playing greedily for a while
costs one interrupted training episode, and its steps still go to the replay.
"""
from __future__ import annotations

import logging
import queue
import time
from pathlib import Path
from typing import Callable

import zenoh

from proto.keys import Keys
from proto.messages import EvalRequest, Evaluation, encode
from proto.rejections import Rejections, defended
from proto.transport import reliable_publisher

from . import checkpoint
from .settings import LearnerSettings

log = logging.getLogger("learner")

PINNED = 4
"""Weights versions held for a pending round, from the one it asks for on: the actor plays
that one, or a newer one if it had not arrived, and a round outlasts the broadcaster's few
recent versions."""


FIELDS = ("eval_round", "eval_actor", "eval_weights_version", "eval_episodes", "eval_score_mean",
          "eval_score_std", "eval_score_min", "eval_score_max", "eval_length_mean", "eval_at_cap",
          "eval_max_steps", "eval_asked_time", "eval_time")
"""The newest round's figures in every metrics row (null before the first)."""


def summarize(result: Evaluation, asked: float, done: float) -> dict:
    """A round's figures, as metrics.jsonl's ``eval_*`` fields give them."""
    scores, lengths = result.scores.astype(float), result.lengths
    return {"eval_round": result.round, "eval_actor": result.actor,
            "eval_weights_version": result.policy_version, "eval_episodes": len(scores),
            "eval_score_mean": round(float(scores.mean()), 1),
            "eval_score_std": round(float(scores.std()), 1),
            "eval_score_min": int(scores.min()), "eval_score_max": int(scores.max()),
            "eval_length_mean": round(float(lengths.mean()), 1),
            "eval_at_cap": int((lengths >= result.max_steps).sum()),
            "eval_max_steps": result.max_steps, "eval_asked_time": round(asked, 3),
            "eval_time": round(done, 3)}


class Evaluations:
    """One round at a time: asked of the live actor with the smallest id, given up when
    that actor goes or ``eval_timeout_s`` passes. A round that scores at least the best
    so far (a tie goes to the newer weights, trained longer) becomes the best."""

    def __init__(self, settings: LearnerSettings, run_dir: Path, carried: dict | None) -> None:
        """``carried``: what a resumed run's checkpoint kept (``carried()``); None afresh."""
        self.settings = settings
        self.best_dir = run_dir / checkpoint.BEST_DIR
        self.round = (carried or {}).get("round", 0)
        self.abandoned = (carried or {}).get("abandoned", 0)
        self.latest: dict | None = (carried or {}).get("latest")
        # A run started afresh under an old run's name replaces its best at the first round.
        self.best = checkpoint.read_best(self.best_dir) if carried else None
        self._pending: tuple[EvalRequest, float, float] | None = None  # request, asked at (wall, monotonic)
        self._results: queue.SimpleQueue[Evaluation] = queue.SimpleQueue()
        self._next = time.monotonic() + settings.eval_interval_s
        self._send: Callable[[EvalRequest], None] | None = None
        self._pinned: dict[int, bytes] = {}  # the pending round's candidate weights, by version

    def attach(self, session: zenoh.Session, keys: Keys, rejections: Rejections) -> None:
        """Answers come from every actor's key; a request goes to its actor's own."""
        publishers: dict[str, zenoh.Publisher] = {}

        def send(request: EvalRequest) -> None:
            if request.actor not in publishers:
                publishers[request.actor] = reliable_publisher(session, keys.evaluate(request.actor))
            publishers[request.actor].put(encode(request))

        self._send = send
        session.declare_subscriber(keys.all_evaluations,
                                   defended(Evaluation, self.on_result, rejections))

    def on_result(self, result: Evaluation, _where: str = "") -> None:
        """An answer, from a Zenoh thread: the training loop takes it at its next tick."""
        self._results.put(result)

    @property
    def enabled(self) -> bool:
        return self.settings.eval_interval_s > 0

    def tick(self, now: float, alive: set[str], version: int, payload_of) -> dict | None:
        """Take an answer, give up a lost round, or ask for the next one, as due. Returns
        the figures of a round answered now, with ``best`` True if it became the best.
        ``payload_of(version)`` gives the encoded weights of a recent version, or None."""
        answered = self._answer(now, payload_of)
        if self._pending is not None:
            if len(self._pinned) < PINNED and version not in self._pinned:
                self._pin(version, payload_of)
            request, _, asked = self._pending
            if request.actor not in alive or now - asked > self.settings.eval_timeout_s:
                self.abandoned += 1
                log.warning("eval round %d given up: actor %s %s; %d given up in the run",
                            request.round, request.actor,
                            "left" if request.actor not in alive else
                            f"did not answer in {self.settings.eval_timeout_s:.0f} s",
                            self.abandoned)
                self._pending, self._pinned = None, {}
                self._next = now
        if self._pending is None and self.enabled and now >= self._next and alive:
            self._ask(min(alive), version, now, payload_of)
        return answered

    def _pin(self, version: int, payload_of) -> None:
        payload = payload_of(version)
        if payload is not None:
            self._pinned[version] = payload

    def _ask(self, actor: str, version: int, now: float, payload_of) -> None:
        s = self.settings
        self.round += 1
        request = EvalRequest(actor, self.round, version, s.eval_seed, s.eval_episodes,
                              s.eval_max_steps)
        self._send(request)
        self._pending = (request, time.time(), now)
        self._pinned = {}
        self._pin(version, payload_of)

    def _answer(self, now: float, payload_of) -> dict | None:
        answered = None
        while True:
            try:
                result = self._results.get_nowait()
            except queue.Empty:
                return answered
            pending = self._pending
            if pending is None or result.round != pending[0].round or result.actor != pending[0].actor:
                continue  # a round given up, answered late
            self._pending = None
            self._next = now + self.settings.eval_interval_s
            answered = summarize(result, pending[1], time.time())
            played = self._pinned.pop(result.policy_version, None) or payload_of(result.policy_version)
            self._pinned = {}
            answered["best"] = self._keep_if_best(answered, played)
            self.latest = answered

    def _keep_if_best(self, figures: dict, payload: bytes | None) -> bool:
        if self.best is not None and figures["eval_score_mean"] < self.best["eval_score_mean"]:
            return False
        if payload is None:
            log.warning("eval round %d played weights v%d, no longer held: not kept as the best",
                        figures["eval_round"], figures["eval_weights_version"])
            return False
        checkpoint.save_best(self.best_dir, payload, figures)
        self.best = figures
        return True

    def counters(self) -> dict:
        """The newest round's figures and the best's, for each metrics row."""
        latest = self.latest or {}
        best = self.best or {}
        return {**{k: latest.get(k) for k in FIELDS}, "eval_rounds_asked": self.round,
                "eval_rounds_given_up": self.abandoned,
                "eval_best_round": best.get("eval_round"),
                "eval_best_score_mean": best.get("eval_score_mean"),
                "eval_best_weights_version": best.get("eval_weights_version")}

    def carried(self) -> dict:
        return {"round": self.round, "abandoned": self.abandoned, "latest": self.latest}


def describe(figures: dict, best_dir: Path) -> str:
    """The learner log's line for a round answered."""
    kept = f"the best so far, kept in {best_dir}" if figures["best"] else "not the best"
    return (f"eval round {figures['eval_round']} ({figures['eval_actor']}, weights "
            f"v{figures['eval_weights_version']}, {figures['eval_episodes']} episodes, cap "
            f"{figures['eval_max_steps']}, {figures['eval_time'] - figures['eval_asked_time']:.0f} s)"
            f" | score mean {figures['eval_score_mean']} std {figures['eval_score_std']} min "
            f"{figures['eval_score_min']} max {figures['eval_score_max']} | length mean "
            f"{figures['eval_length_mean']:.0f}, {figures['eval_at_cap']}/"
            f"{figures['eval_episodes']} at the cap | {kept}")

