"""agvmarl.experiments.stats against scipy (a test dependency only: the project needs none)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvmarl.experiments import stats

scipy_stats = pytest.importorskip("scipy.stats", reason="the statistics are checked against scipy")
special = pytest.importorskip("scipy.special")


@pytest.mark.parametrize("df", [1, 2, 3.5, 4, 9, 30, 250])
def test_t_distribution_matches_scipy(df: float) -> None:
    for p in (0.6, 0.9, 0.95, 0.975, 0.995, 0.9995):
        assert stats.t_ppf(p, df) == pytest.approx(scipy_stats.t.ppf(p, df), rel=1e-9)
        assert stats.t_ppf(1 - p, df) == pytest.approx(scipy_stats.t.ppf(1 - p, df), rel=1e-9)
    for t in (-7.0, -1.3, 0.0, 0.4, 2.2, 12.0):
        assert stats.t_cdf(t, df) == pytest.approx(scipy_stats.t.cdf(t, df), rel=1e-9, abs=1e-14)


def test_incomplete_beta_matches_scipy() -> None:
    for a, b in ((0.5, 0.5), (1.0, 3.0), (2.5, 0.5), (20.0, 7.0), (150.0, 0.5)):
        for x in (0.01, 0.3, 0.5, 0.77, 0.999):
            assert stats.betainc(a, b, x) == pytest.approx(special.betainc(a, b, x), rel=1e-9)


def samples(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(10.0, 3.0, n)


@pytest.mark.parametrize("n", [2, 3, 5, 12])
def test_t_interval_matches_scipy(n: int) -> None:
    x = samples(n, n)
    mean, half = stats.mean_ci(x, 0.95)
    low, high = scipy_stats.t.interval(0.95, n - 1, loc=x.mean(), scale=scipy_stats.sem(x))
    assert (mean - half, mean + half) == pytest.approx((low, high), rel=1e-9)


@pytest.mark.parametrize(("n_a", "n_b"), [(2, 2), (3, 5), (5, 5), (10, 4)])
def test_welch_matches_scipy(n_a: int, n_b: int) -> None:
    a, b = samples(n_a, 1) + 2.0, samples(n_b, 2) * 1.7
    d = stats.welch_difference(a, b, 0.95)
    ref = scipy_stats.ttest_ind(a, b, equal_var=False)
    assert d.t == pytest.approx(ref.statistic, rel=1e-9)
    assert d.p_value == pytest.approx(ref.pvalue, rel=1e-7)
    assert d.df == pytest.approx(ref.df, rel=1e-9)
    ci = ref.confidence_interval(0.95)
    assert (d.low, d.high) == pytest.approx((ci.low, ci.high), rel=1e-8)


@pytest.mark.parametrize("n", [1, 3, 4, 5, 7, 8, 20, 101])
def test_iqm_is_scipys_trimmed_mean(n: int) -> None:
    x = samples(n, 100 + n)
    assert stats.iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25), rel=1e-12)


def test_sign_test_matches_scipys_binomial_test() -> None:
    for wins, losses in ((0, 1), (1, 4), (5, 5), (9, 1), (12, 30), (100, 70)):
        ref = scipy_stats.binomtest(wins, wins + losses, 0.5).pvalue
        assert stats.sign_test_p(wins, losses) == pytest.approx(ref, rel=1e-9)


def _scipy_interval(strata: list[np.ndarray], resamples: int) -> tuple[float, float]:
    """scipy's percentile bootstrap of the pooled trimmed mean, each sample resampled on
    its own: a stratified bootstrap by another implementation."""

    def pooled_iqm(*groups: np.ndarray, axis: int = -1) -> np.ndarray:
        return scipy_stats.trim_mean(np.concatenate(groups, axis=axis), 0.25, axis=axis)

    result = scipy_stats.bootstrap(
        tuple(strata),
        pooled_iqm,
        n_resamples=resamples,
        confidence_level=0.95,
        method="percentile",
        paired=False,
        vectorized=True,
        rng=np.random.default_rng(7),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


@pytest.mark.parametrize("sizes", [(5,), (5, 5), (3, 8, 4)], ids=["runs", "2 layouts", "3 tasks"])
def test_iqm_interval_is_the_stratified_bootstrap(sizes: tuple[int, ...]) -> None:
    rng = np.random.default_rng(sum(sizes))
    strata = [rng.normal(10.0 * (k + 1), 2.0 + k, n) for k, n in enumerate(sizes)]
    estimate, low, high = stats.iqm_interval(strata, 0.95, resamples=20_000)
    assert estimate == pytest.approx(scipy_stats.trim_mean(np.concatenate(strata), 0.25))
    ref_low, ref_high = _scipy_interval(strata, 20_000)
    # Two Monte Carlo estimates of the same quantiles: they agree to a few % of the width.
    width = ref_high - ref_low
    assert low == pytest.approx(ref_low, abs=0.04 * width)
    assert high == pytest.approx(ref_high, abs=0.04 * width)
    assert low <= estimate <= high


def test_iqm_interval_edge_cases() -> None:
    assert all(math.isnan(v) for v in stats.iqm_interval([[], [math.nan]]))
    estimate, low, high = stats.iqm_interval([[3.0], [5.0]])  # nothing to resample
    assert estimate == 4.0 and math.isnan(low) and math.isnan(high)
    # The same seed, the same interval: tables are made the same every time.
    x = samples(6, 3)
    assert stats.iqm_interval([x]) == stats.iqm_interval([x])
    assert stats.iqm_interval([x], seed=1) != stats.iqm_interval([x])
    s = stats.summarize(x)
    assert (s.iqm, s.iqm_low, s.iqm_high) == stats.iqm_interval([x])
