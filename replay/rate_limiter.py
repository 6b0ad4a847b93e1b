"""When the learner may sample and actors may insert (Reverb's MinSize + SampleToInsertRatio)."""
from __future__ import annotations


class DeadlockRisk(ValueError):
    pass


class SampleToInsertRatio:
    """Keeps transitions sampled close to ``samples_per_insert`` x transitions inserted.

    ``diff = inserted * samples_per_insert - sampled`` must stay within ``tolerance``
    inserts' worth of samples of its value at ``min_size``: sampling waits when the
    learner is ahead, inserting waits when the actors are ahead. Nothing is sampled
    below ``min_size`` transitions; ``samples_per_insert <= 0`` turns the ratio off.
    """

    def __init__(self, samples_per_insert: float, min_size: int, tolerance: float) -> None:
        self.samples_per_insert = samples_per_insert
        self.min_size = min_size
        buffer = tolerance * samples_per_insert
        self._min_diff = samples_per_insert * min_size - buffer
        self._max_diff = samples_per_insert * min_size + buffer
        # As Reverb does: a window narrower than one insert's or one sample's step of the
        # diff could block both sides for good.
        if self.enabled and self._max_diff - self._min_diff < 2 * max(1.0, samples_per_insert):
            raise DeadlockRisk(f"--rate-tolerance {tolerance:g} is too small for "
                             f"--samples-per-insert {samples_per_insert:g}: inserts and samples "
                             f"could block each other for good; give at least "
                             f"{max(1.0, 1 / samples_per_insert):g}")

    @classmethod
    def unlimited(cls) -> "SampleToInsertRatio":
        """No ratio and no minimum size: every request goes."""
        return cls(0.0, 0, 0.0)

    @property
    def enabled(self) -> bool:
        return self.samples_per_insert > 0

    def _diff(self, inserted: int, sampled: int) -> float:
        return inserted * self.samples_per_insert - sampled

    def can_sample(self, size: int, inserted: int, sampled: int, n: int) -> bool:
        if size < self.min_size:
            return False
        # A batch wider than the whole window goes once the learner is as far behind as
        # it may be: else it would wait for ever.
        diff = self._diff(inserted, sampled)
        return not self.enabled or diff - n >= self._min_diff or diff >= self._max_diff

    def can_insert(self, size: int, inserted: int, sampled: int, n: int) -> bool:
        if not self.enabled or size < self.min_size:
            return True
        diff = self._diff(inserted, sampled)
        return diff + n * self.samples_per_insert <= self._max_diff or diff <= self._min_diff


class CreditLine:
    """The actors whose credit request was refused and that still wait, in the order of
    their first refusal: an actor's request goes to the rate limiter only once no one waits
    ahead of it, so that small chunks cannot pass a large one for ever, nor an actor that
    asks again at once pass the others. An actor that has not asked again for ``stale_s``
    seconds (gone) loses its place, so that it holds no one."""

    def __init__(self, stale_s: float = 3.0) -> None:
        self.stale_s = stale_s
        self._asked: dict[str, float] = {}  # waiting actor: when it last asked; in line order

    @property
    def first(self) -> str | None:
        return next(iter(self._asked), None)

    def ahead_of(self, actor: str, now: float) -> bool:
        """Whether another actor waits ahead of ``actor``; then ``actor`` waits in line too."""
        for name in [n for n, asked in self._asked.items() if now - asked > self.stale_s]:
            del self._asked[name]
        ahead = self.first not in (None, actor)
        if ahead:
            self._asked[actor] = now  # a new one goes last; one in line keeps its place
        return ahead

    def answered(self, actor: str, granted: bool, now: float) -> None:
        """Record the rate limiter's answer to ``actor``: granted, it leaves the line;
        refused, it waits (last, if it was not in line)."""
        if granted:
            self._asked.pop(actor, None)
        else:
            self._asked[actor] = now
