"""The range of a numeric setting, declared on its field:
``gamma: Annotated[float, Range(0, 1)] = 0.99``. Every flag and environment variable of a
service is checked against it before the service starts."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    """``low`` itself is out of range (a rate or an interval that must be positive)."""

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    def __str__(self) -> str:
        low = f"{self.low:g}"
        if self.high == math.inf:
            return f"more than {low}" if self.low_open else f"{low} or more"
        return f"from {low} to {self.high:g}" + (f" ({low} excluded)" if self.low_open else "")


POSITIVE = Range(0, low_open=True)
NON_NEGATIVE = Range(0)
AT_LEAST_ONE = Range(1)
FRACTION = Range(0, 1)
