"""Success rates with 95% Wilson score intervals, and means of per-rollout scores with a 95% bootstrap
interval.

Why Wilson: with 2-50 episodes per cell and rates near 0 or 1, the normal (Wald) interval collapses to a
point or leaves [0, 1]; Wilson's does neither and is the usual choice for small-sample proportions.

Why a bootstrap for the kitchen's score (tasks completed per rollout, an integer 0-7, mostly 0-4): it is
no proportion, and its distribution is lumpy and bounded, so the percentile bootstrap of the mean
(:func:`bootstrap_mean_interval`: resample the rollouts with replacement, take the 2.5th and 97.5th
percentiles of the resampled means) assumes no shape. It is seeded, so a report's interval is
reproducible: the same scores and seed give the same bounds. 10 000 resamples put the Monte Carlo
error of each bound near 0.01 tasks at 150 rollouts of spread 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["wilson_interval", "Rate", "rate", "bootstrap_mean_interval", "MeanScore", "mean_score"]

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


#: resamples of :func:`bootstrap_mean_interval` (module docstring)
N_BOOTSTRAP = 10_000


def bootstrap_mean_interval(
    values: Sequence[float], n_resamples: int = N_BOOTSTRAP, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values``: ``n_resamples`` resamples of the same size,
    drawn with replacement by ``numpy.random.default_rng(seed)``, and the ``(1 - level) / 2`` and
    ``(1 + level) / 2`` quantiles of their means. One value (or identical ones) gives a point; none gives
    (nan, nan)."""
    import numpy as np

    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), e.g. 0.95, got {level}")
    x = np.asarray(list(values), dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"values must be a flat sequence of finite numbers, got {list(values)[:10]}")
    if x.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = np.empty(n_resamples)
    # in blocks, so 10k resamples of thousands of rollouts stay a few MB
    block = max(1, 2_000_000 // x.size)
    for start in range(0, n_resamples, block):
        stop = min(n_resamples, start + block)
        means[start:stop] = x[rng.integers(0, x.size, size=(stop - start, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(lo), float(hi)


@dataclass(frozen=True)
class MeanScore:
    """Per-rollout scores (e.g. kitchen tasks completed), their mean and its 95% bootstrap interval."""

    scores: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.scores)

    @property
    def mean(self) -> float:
        return sum(self.scores) / self.n if self.n else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        return bootstrap_mean_interval(self.scores)

    def to_dict(self) -> dict:
        lo, hi = self.ci
        return {"n": self.n, "mean": self.mean, "ci95": [lo, hi]}

    def fmt(self) -> str:
        """``3.12 [2.95, 3.28] (n=150)``: the mean, its bootstrap interval, the rollouts."""
        if not self.n:
            return "n/a"
        lo, hi = self.ci
        return f"{self.mean:.2f} [{lo:.2f}, {hi:.2f}] (n={self.n})"


def mean_score(scores: Sequence[float]) -> MeanScore:
    """Pool per-rollout scores (over seeds) into one :class:`MeanScore`."""
    return MeanScore(tuple(float(v) for v in scores))
