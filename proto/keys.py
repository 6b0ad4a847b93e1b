"""Zenoh key expressions, all namespaced by run id: ``dino/<run>/...``."""
from __future__ import annotations

from dataclasses import dataclass

ROOT = "dino"


def _check_segment(value: str, what: str) -> str:
    if not value or any(c in value for c in "/*$?#"):
        raise ValueError(f"{what} {value!r} must be non-empty and free of / * $ ? #")
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run."""

    run: str

    def __post_init__(self) -> None:
        _check_segment(self.run, "run id")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run}"

    # actor -> replay
    def transitions(self, actor: str) -> str:
        return f"{self.prefix}/transitions/{_check_segment(actor, 'actor id')}"

    @property
    def all_transitions(self) -> str:
        return f"{self.prefix}/transitions/*"

    # actor -> learner
    def episodes(self, actor: str) -> str:
        return f"{self.prefix}/episodes/{_check_segment(actor, 'actor id')}"

    @property
    def all_episodes(self) -> str:
        return f"{self.prefix}/episodes/*"

    def actor_status(self, actor: str) -> str:
        return f"{self.prefix}/actor_status/{_check_segment(actor, 'actor id')}"

    @property
    def all_actor_status(self) -> str:
        return f"{self.prefix}/actor_status/*"

    # learner <-> one actor: evaluation while training
    def evaluate(self, actor: str) -> str:
        return f"{self.prefix}/evaluate/{_check_segment(actor, 'actor id')}"

    @property
    def all_evaluate(self) -> str:
        return f"{self.prefix}/evaluate/*"

    def evaluations(self, actor: str) -> str:
        return f"{self.prefix}/evaluations/{_check_segment(actor, 'actor id')}"

    @property
    def all_evaluations(self) -> str:
        return f"{self.prefix}/evaluations/*"

    # learner <-> replay
    @property
    def sample(self) -> str:
        return f"{self.prefix}/replay/sample"

    @property
    def priorities(self) -> str:
        return f"{self.prefix}/replay/priorities"

    # actor <-> replay: the rate limiter's credit
    @property
    def credit(self) -> str:
        return f"{self.prefix}/replay/credit"

    @property
    def replay_stats(self) -> str:
        return f"{self.prefix}/replay/stats"

    # learner -> actors
    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights/broadcast"

    @property
    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    @property
    def progress(self) -> str:
        return f"{self.prefix}/learner/progress"

    # liveliness tokens: one per running service instance
    def alive(self, role: str, name: str) -> str:
        return f"{self.prefix}/alive/{_check_segment(role, 'role')}/{_check_segment(name, 'name')}"

    def all_alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{_check_segment(role, 'role')}/*"
