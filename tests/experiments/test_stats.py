import math

import numpy as np
import pytest

from agvmarl.experiments.stats import betainc, iqm, mean_ci, summarize, t_cdf, t_ppf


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
