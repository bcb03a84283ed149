"""Small, exact statistics for reporting runs: Student-t quantiles, confidence intervals, IQM
with a stratified bootstrap interval, Welch's test, the sign test.

The t quantile is computed from the regularised incomplete beta function (a Lentz continued
fraction, as in Numerical Recipes §6.4), inverted by bisection, so the project needs no scipy
(the tests check every function against scipy where it is installed).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

_EPS = 1e-15
_TINY = 1e-300


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            return h
    raise ArithmeticError(f"incomplete beta did not converge for a={a}, b={b}, x={x}")


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b) for a, b > 0 and 0 <= x <= 1."""
    if a <= 0 or b <= 0:
        raise ValueError("betainc needs a > 0 and b > 0")
    if not 0.0 <= x <= 1.0:
        raise ValueError("betainc needs 0 <= x <= 1")
    if x in (0.0, 1.0):
        return x
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    # The continued fraction converges fast for x < (a+1)/(a+b+2); use the symmetry otherwise.
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` (> 0, not necessarily integer) degrees of freedom."""
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    if math.isinf(t):
        return 1.0 if t > 0 else 0.0
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_ppf(p: float, df: float) -> float:
    """The p-quantile of Student's t with ``df`` degrees of freedom: t_ppf(0.975, 4) = 2.7764."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_ppf(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, hi * 2.0
        if hi > 1e300:
            return math.inf
    # Bisection: the CDF is monotone and ~60 halvings reach double precision.
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def _clean(samples: Iterable[float]) -> np.ndarray:
    x = np.asarray(list(samples), dtype=float).ravel()
    return x[np.isfinite(x)]


def mean_ci(samples: Iterable[float], confidence: float = 0.95) -> tuple[float, float]:
    """``(mean, half_width)`` of the Student-t confidence interval over the finite samples.

    The half width is ``t_{(1+c)/2, n-1} · sd / sqrt(n)`` with the sample standard deviation
    (ddof = 1); it is NaN for fewer than two samples (no spread can be estimated), and the mean
    is NaN for none.
    """
    x = _clean(samples)
    n = x.size
    if n == 0:
        return math.nan, math.nan
    mean = float(x.mean())
    if n < 2:
        return mean, math.nan
    sd = float(x.std(ddof=1))
    return mean, t_ppf(0.5 + confidence / 2.0, n - 1) * sd / math.sqrt(n)


def iqm(samples: Iterable[float]) -> float:
    """Interquartile mean: the mean of the samples left after cutting ⌊n/4⌋ from each end.

    Same convention as ``scipy.stats.trim_mean(x, 0.25)`` and rliable's IQM over runs; for
    n < 4 nothing is cut and it is the plain mean.
    """
    x = np.sort(_clean(samples))
    n = x.size
    if n == 0:
        return math.nan
    cut = n // 4
    return float(x[cut : n - cut].mean())


# The IQM's bootstrap interval: resamples drawn, and the seed of their generator (fixed, so
# that a table is the same every time it is made).
IQM_RESAMPLES = 2000
IQM_SEED = 0


def iqm_interval(
    strata: Sequence[Iterable[float]],
    confidence: float = 0.95,
    resamples: int = IQM_RESAMPLES,
    seed: int = IQM_SEED,
) -> tuple[float, float, float]:
    """``(iqm, low, high)``: the IQM of the finite samples of all ``strata`` pooled, and its
    stratified percentile bootstrap interval.

    Each of ``resamples`` resamples draws, within every stratum (e.g. a task or layout:
    the runs of one), as many samples as it holds, with replacement, and takes the IQM of
    them all; ``low`` and ``high`` are the ``(1 ∓ confidence) / 2`` quantiles of those IQMs
    (rliable's interval estimate of the IQM over runs and tasks). The generator is NumPy's
    ``default_rng(seed)``. The interval is NaN when no stratum has two samples (nothing to
    resample), all of it NaN when there are no samples.
    """
    groups = [x for x in (_clean(s) for s in strata) if x.size]
    if not groups:
        return math.nan, math.nan, math.nan
    estimate = iqm(np.concatenate(groups))
    if all(x.size < 2 for x in groups):
        return estimate, math.nan, math.nan
    rng = np.random.default_rng(seed)
    draws = np.concatenate([x[rng.integers(0, x.size, (resamples, x.size))] for x in groups], 1)
    draws.sort(axis=1)
    cut = draws.shape[1] // 4  # as iqm(): ⌊n/4⌋ off each end
    boot = draws[:, cut : draws.shape[1] - cut].mean(axis=1)
    low, high = np.quantile(boot, [(1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0])
    return estimate, float(low), float(high)


@dataclass(frozen=True)
class Summary:
    """Statistics of one metric over runs (seeds); ``iqm_low``/``iqm_high``: the IQM's 95 %
    bootstrap interval over the runs (:func:`iqm_interval`, one stratum)."""

    n: int
    mean: float
    sd: float
    half_width: float
    iqm: float
    median: float
    iqm_low: float = math.nan
    iqm_high: float = math.nan

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def summarize(samples: Iterable[float], confidence: float = 0.95) -> Summary:
    """Mean, sd, t-interval half width, IQM (with its bootstrap interval at the same
    ``confidence``) and median of the finite samples."""
    x = _clean(samples)
    mean, half = mean_ci(x, confidence)
    sd = float(x.std(ddof=1)) if x.size > 1 else math.nan
    median = float(np.median(x)) if x.size else math.nan
    middle, low, high = iqm_interval([x], confidence)
    return Summary(int(x.size), mean, sd, half, middle, median, low, high)


@dataclass(frozen=True)
class Difference:
    """Welch's comparison of two groups of runs: ``mean(a) - mean(b)`` and its t-interval."""

    n_a: int
    n_b: int
    diff: float
    half_width: float
    df: float
    t: float
    p_value: float

    @property
    def low(self) -> float:
        return self.diff - self.half_width

    @property
    def high(self) -> float:
        return self.diff + self.half_width


def welch_difference(
    a: Iterable[float], b: Iterable[float], confidence: float = 0.95
) -> Difference:
    """Difference of the means of ``a`` and ``b`` with Welch's t-interval and two-sided p.

    Unequal variances are allowed: the standard error is ``sqrt(s_a²/n_a + s_b²/n_b)`` and
    the degrees of freedom follow Welch–Satterthwaite. Needs two finite samples in each group
    (else the interval, t and p are NaN). Two constant groups give a zero standard error: the
    interval is then a point, and p is 1 for equal means and 0 for different ones.
    """
    x, y = _clean(a), _clean(b)
    n_a, n_b = int(x.size), int(y.size)
    diff = float(x.mean() - y.mean()) if n_a and n_b else math.nan
    if n_a < 2 or n_b < 2:
        return Difference(n_a, n_b, diff, math.nan, math.nan, math.nan, math.nan)
    va, vb = float(x.var(ddof=1)) / n_a, float(y.var(ddof=1)) / n_b
    se = math.sqrt(va + vb)
    if se == 0.0:
        p = 1.0 if diff == 0.0 else 0.0
        return Difference(n_a, n_b, diff, 0.0, math.inf, math.copysign(math.inf, diff), p)
    df = (va + vb) ** 2 / (va**2 / (n_a - 1) + vb**2 / (n_b - 1))
    t = diff / se
    p = 2.0 * (1.0 - t_cdf(abs(t), df))
    return Difference(n_a, n_b, diff, t_ppf(0.5 + confidence / 2.0, df) * se, df, t, p)


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided sign test: p of a split at least as uneven as ``wins``:``losses``.

    Under the null each of the ``n = wins + losses`` untied pairs goes either way with
    probability 1/2, so ``p = min(1, 2 · P[Binomial(n, 1/2) <= min(wins, losses)])``; NaN
    when there is no untied pair. Ties are the caller's to drop.
    """
    if wins < 0 or losses < 0:
        raise ValueError(f"wins and losses must be >= 0, got {wins}, {losses}")
    n = wins + losses
    if n == 0:
        return math.nan
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1))
    return min(1.0, tail / 2 ** (n - 1))  # exact integer division: no overflow at large n
