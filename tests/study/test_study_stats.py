"""Wilson score interval against published values and its basic properties."""

from __future__ import annotations

import pytest

from lerobot_normals.study.stats import Rate, rate, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # Reference values of the 95% Wilson score interval (e.g. Newcombe 1998, Table I; R binom::binom.wilson).
        (0, 10, 0.0, 0.2775),
        (1, 10, 0.0179, 0.4042),
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
    ],
)
def test_wilson_matches_reference_values(k: int, n: int, lo: float, hi: float) -> None:
    got_lo, got_hi = wilson_interval(k, n)
    assert got_lo == pytest.approx(lo, abs=1e-4)
    assert got_hi == pytest.approx(hi, abs=1e-4)


def test_wilson_is_symmetric_and_contains_the_rate() -> None:
    for n in (1, 2, 7, 50):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            lo2, hi2 = wilson_interval(n - k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            assert lo == pytest.approx(1 - hi2, abs=1e-12)
            assert hi == pytest.approx(1 - lo2, abs=1e-12)


def test_wilson_narrows_with_more_trials() -> None:
    widths = [wilson_interval(n // 2, n)[1] - wilson_interval(n // 2, n)[0] for n in (10, 50, 200)]
    assert widths[0] > widths[1] > widths[2]


def test_wilson_rejects_impossible_counts() -> None:
    for k, n in ((3, 2), (-1, 5), (0, -1)):
        with pytest.raises(ValueError):
            wilson_interval(k, n)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_rate_pools_outcomes_and_formats() -> None:
    r = rate([True, False, True, True])
    assert (r.successes, r.n, r.rate) == (3, 4, 0.75)
    assert r.fmt().startswith("75% [") and r.fmt().endswith("(3/4)")
    d = r.to_dict()
    assert d["ci95"] == list(wilson_interval(3, 4))
    assert Rate(0, 0).fmt() == "n/a"


def test_bootstrap_matches_the_exact_resampling_distribution() -> None:
    from lerobot_normals.study.stats import bootstrap_mean_interval

    # [0, 0, 0, 1]: a resample's mean is K/4 with K ~ Binomial(4, 1/4): P(K=0) = 0.316 > 0.025, so the
    # lower bound is 0; P(K<=2) = 0.949 < 0.975 <= P(K<=3) = 0.996, so the upper bound is 3/4.
    assert bootstrap_mean_interval([0, 0, 0, 1]) == (0.0, 0.75)
    # [0, 1]: means 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4, so the interval is all of [0, 1]
    assert bootstrap_mean_interval([0, 1]) == (0.0, 1.0)
    # identical values: every resample's mean is that value
    assert bootstrap_mean_interval([3, 3, 3]) == (3.0, 3.0)
    assert all(v != v for v in bootstrap_mean_interval([]))  # nan: no rollouts


def test_bootstrap_agrees_with_the_normal_approximation_for_many_rollouts() -> None:
    from lerobot_normals.study.stats import bootstrap_mean_interval

    # 100 rollouts, half scoring 0, half 2: mean 1, standard error 1/sqrt(100) = 0.1, so about 1 +- 0.196
    lo, hi = bootstrap_mean_interval([0.0, 2.0] * 50)
    assert lo == pytest.approx(1 - 0.196, abs=0.02)
    assert hi == pytest.approx(1 + 0.196, abs=0.02)


def test_bootstrap_is_seeded_and_checks_its_arguments() -> None:
    from lerobot_normals.study.stats import bootstrap_mean_interval, mean_score

    scores = [0, 1, 2, 3, 4, 4, 3, 1, 0, 2, 2]
    assert bootstrap_mean_interval(scores, seed=7) == bootstrap_mean_interval(scores, seed=7)
    for bad in ({"n_resamples": 0}, {"level": 1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            bootstrap_mean_interval(scores, **bad)
    with pytest.raises(ValueError, match="finite"):
        bootstrap_mean_interval([1.0, float("nan")])
    m = mean_score(scores)
    assert m.n == 11 and m.mean == pytest.approx(2.0)
    assert m.fmt().startswith("2.00 [") and m.fmt().endswith("(n=11)")
    assert m.to_dict()["ci95"] == list(m.ci)
    assert mean_score([]).fmt() == "n/a"
