import math

import numpy as np
import pytest

from agvmarl.experiments.stats import (
    betainc,
    iqm,
    mean_ci,
    sign_test_p,
    summarize,
    t_cdf,
    t_ppf,
    welch_difference,
)


@pytest.mark.parametrize(
    ("p", "df", "expected"),
    [
        (0.975, 1, 12.7062),
        (0.975, 2, 4.3027),
        (0.975, 4, 2.7764),
        (0.975, 9, 2.2622),
        (0.975, 10, 2.2281),
        (0.975, 30, 2.0423),
        (0.95, 5, 2.0150),
        (0.995, 4, 4.6041),
        (0.9, 3, 1.6377),
        (0.975, 1e7, 1.9600),
    ],
)
def test_t_quantile_matches_tables(p, df, expected):
    assert t_ppf(p, df) == pytest.approx(expected, abs=1e-4)


def test_t_quantile_is_the_inverse_of_the_cdf_and_symmetric():
    for df in (0.7, 1, 2.5, 7, 50):
        for p in (0.6, 0.9, 0.975, 0.999):
            q = t_ppf(p, df)
            assert t_cdf(q, df) == pytest.approx(p, abs=1e-12)
            assert t_ppf(1 - p, df) == pytest.approx(-q, rel=1e-10)
    assert t_ppf(0.5, 3) == 0.0
    # df = 1 is the Cauchy distribution: quantile tan(pi (p - 1/2)).
    assert t_ppf(0.9, 1) == pytest.approx(math.tan(math.pi * 0.4), rel=1e-10)


def test_incomplete_beta_known_values():
    assert betainc(1, 1, 0.3) == pytest.approx(0.3)  # uniform
    assert betainc(2, 3, 0.4) == pytest.approx(0.5248)  # 1 - sum of binomial terms
    assert betainc(0.5, 0.5, 0.5) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        t_ppf(1.0, 3)


def test_mean_ci_by_hand():
    mean, half = mean_ci([1, 2, 3, 4, 5])
    sd = math.sqrt(2.5)  # 1.5811
    assert mean == 3.0
    assert half == pytest.approx(2.7764451 * sd / math.sqrt(5), rel=1e-6)
    assert half == pytest.approx(1.9632, abs=1e-4)
    # NaNs (a run without finished legs) are left out, one sample has no interval.
    assert mean_ci([1, 2, 3, 4, 5, float("nan")]) == pytest.approx((mean, half))
    m1, h1 = mean_ci([7.0])
    assert m1 == 7.0 and math.isnan(h1)
    assert all(math.isnan(v) for v in mean_ci([]))
    # 90 % interval of two samples: t_{0.95,1} = 6.3138.
    assert mean_ci([0, 2], confidence=0.9)[1] == pytest.approx(6.3138, abs=1e-3)


def test_interquartile_mean():
    assert iqm([1, 2, 3, 4, 5]) == 3.0  # cuts one each end
    assert iqm([5, 1, 100, 3, 2]) == pytest.approx(10 / 3)  # [2, 3, 5]
    assert iqm(range(1, 9)) == 4.5  # cuts two each end: mean(3..6)
    assert iqm([1, 2, 10]) == pytest.approx(13 / 3)  # n < 4: the mean
    assert iqm([-1e9, 0, 1, 2, 3, 4, 1e9, 5]) == pytest.approx(np.mean([1, 2, 3, 4]))
    assert math.isnan(iqm([]))


def test_summary():
    s = summarize([1, 2, 3, 4, 5])
    assert (s.n, s.mean, s.median, s.iqm) == (5, 3.0, 3.0, 3.0)
    assert s.sd == pytest.approx(1.5811, abs=1e-4)
    assert (s.low, s.high) == pytest.approx((3 - 1.9632, 3 + 1.9632), abs=1e-4)


def test_welch_difference_by_hand():
    # Equal sizes and variances: se = sqrt(1/3 + 1/3), df = 2 (n - 1) = 4, t_{0.975,4} = 2.7764.
    d = welch_difference([4, 5, 6], [1, 2, 3])
    se = math.sqrt(2 / 3)
    assert (d.n_a, d.n_b, d.diff, d.df) == (3, 3, 3.0, pytest.approx(4.0))
    assert d.half_width == pytest.approx(2.7764451 * se, rel=1e-6)
    assert d.t == pytest.approx(3 / se)  # 3.6742
    # Two-sided p from the t distribution with 4 dof: 2 (1 - F(3.6742)) = 0.02131.
    assert d.p_value == pytest.approx(0.021312, abs=1e-6)
    assert (d.low, d.high) == pytest.approx((3 - 2.2670, 3 + 2.2670), abs=1e-4)
    # Antisymmetric in its arguments.
    r = welch_difference([1, 2, 3], [4, 5, 6])
    assert (r.diff, r.t, r.p_value) == pytest.approx((-d.diff, -d.t, d.p_value))


def test_welch_difference_unequal_variances():
    a, b = [106.9, 108.1, 105.2], [107.1, 104.0, 109.5, 103.3]
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 4
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 3)  # Welch-Satterthwaite: 4.5999
    d = welch_difference(a, b)
    assert d.df == pytest.approx(df) and d.df == pytest.approx(4.59986, abs=1e-5)
    assert d.diff == pytest.approx(np.mean(a) - np.mean(b))
    assert d.half_width == pytest.approx(t_ppf(0.975, df) * math.sqrt(va + vb))
    # Reference values of a Welch test on the same numbers (t = 0.45563, p = 0.66935).
    assert (d.t, d.p_value) == pytest.approx((0.455633, 0.669348), abs=1e-6)


def test_welch_difference_degenerate_groups():
    one = welch_difference([1.0], [2.0, 3.0])
    assert one.diff == -1.5 and math.isnan(one.half_width) and math.isnan(one.p_value)
    assert math.isnan(welch_difference([], [1, 2]).diff)
    same = welch_difference([2.0, 2.0], [2.0, 2.0, float("nan")])
    assert (same.diff, same.half_width, same.p_value, same.n_b) == (0.0, 0.0, 1.0, 2)
    apart = welch_difference([3.0, 3.0], [2.0, 2.0])
    assert (apart.diff, apart.half_width, apart.p_value) == (1.0, 0.0, 0.0)


def test_sign_test_by_hand():
    # 10 : 0 -> 2 * C(10, 0) / 2**10; 4 : 1 -> 2 * (C(5,0) + C(5,1)) / 32 = 12 / 32.
    assert sign_test_p(10, 0) == pytest.approx(2 / 1024)
    assert sign_test_p(4, 1) == pytest.approx(0.375)
    assert sign_test_p(1, 4) == sign_test_p(4, 1)
    assert sign_test_p(3, 3) == 1.0  # 2 * 42/64 > 1: capped
    assert math.isnan(sign_test_p(0, 0))
    with pytest.raises(ValueError, match="wins and losses"):
        sign_test_p(-1, 2)


def test_sign_test_stays_exact_for_many_pairs():
    # 2**1200 overflows a float; the split 600 : 600 is as even as can be.
    assert sign_test_p(600, 600) == 1.0
    assert sign_test_p(1200, 0) == 0.0  # 2 / 2**1200 underflows to 0 as a float
