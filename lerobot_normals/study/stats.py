"""Success rates with 95% Wilson score intervals.

Why Wilson: with 2-50 episodes per cell and rates near 0 or 1, the normal (Wald) interval collapses to a
point or leaves [0, 1]; Wilson's does neither and is the usual choice for small-sample proportions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["wilson_interval", "Rate", "rate"]

Z95 = 1.959963984540054  # two-sided 95% standard-normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for ``successes`` out of ``n`` trials; (0, 1) when ``n`` is 0."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # k = 0 and k = n give exactly 0 and 1 in exact arithmetic; do not let float round-off move them.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


@dataclass(frozen=True)
class Rate:
    """k successes out of n, with the rate and its 95% Wilson interval."""

    successes: int
    n: int

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    def to_dict(self) -> dict:
        lo, hi = self.ci
        return {"successes": self.successes, "n": self.n, "rate": self.rate, "ci95": [lo, hi]}

    def fmt(self) -> str:
        """``42% [28, 57] (21/50)``: percent, Wilson interval in percent, raw counts."""
        if not self.n:
            return "n/a"
        lo, hi = self.ci
        return f"{100 * self.rate:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}] ({self.successes}/{self.n})"


def rate(outcomes: list[bool]) -> Rate:
    """Pool episode outcomes (over seeds) into one :class:`Rate`."""
    return Rate(successes=int(sum(bool(o) for o in outcomes)), n=len(outcomes))
