"""Interval estimates for evaluation figures, and the one rounding of numbers for JSON.

Rates get a 95% Wilson score interval (:func:`wilson_interval`), means a
Student-t interval (:func:`mean_interval`). Plain numpy and the standard
library: no scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / n``.

    The interval R's ``prop.test(x, n, correct = FALSE)`` and statsmodels'
    ``proportion_confint(x, n, method="wilson")`` give; unlike the normal
    approximation it stays inside [0, 1] and is not empty at 0 or n
    successes (Wilson 1927; Newcombe 1998, method 3).

    Raises:
        ValueError: ``n < 1``, ``successes`` outside ``0..n``, or a confidence
            outside (0, 1).
    """
    if n < 1:
        raise ValueError(f"wilson_interval: need n >= 1 trials, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must lie in 0..{n}, got {successes}")
    if not 0 < confidence < 1:
        raise ValueError(f"wilson_interval: confidence must lie in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    z2n = z * z / n
    centre = (p + z2n / 2) / (1 + z2n)
    half = z / (1 + z2n) * math.sqrt(p * (1 - p) / n + z2n / (4 * n))
    # Clamp the rounding error at the ends: at 0 successes the bound is 0 exactly.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """The CDF of Student's t distribution with ``df`` degrees of freedom."""
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p``-quantile of Student's t distribution (bisection on :func:`t_cdf`)."""
    if not 0 < p < 1:
        raise ValueError(f"t_quantile: p must lie in (0, 1), got {p}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = (lo + hi) / 2.0
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return (lo + hi) / 2.0


@dataclass(frozen=True)
class Estimate:
    """A mean (or a rate) with its interval; ``low``/``high`` are NaN when it has none."""

    value: float
    low: float
    high: float
    n: int

    def to_dict(self) -> dict:
        return {"value": json_number(self.value), "low": json_number(self.low), "high": json_number(self.high), "n": self.n}


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> Estimate:
    """The sample mean with a Student-t interval (no interval for fewer than two values)."""
    x = np.asarray(values, dtype=np.float64)
    n = int(x.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return Estimate(mean, math.nan, math.nan, n)
    half = t_quantile(0.5 + confidence / 2, n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return Estimate(mean, mean - half, mean + half, n)


def rate_interval(successes: int, n: int, confidence: float = 0.95) -> Estimate:
    """``successes / n`` with its Wilson interval."""
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    lo, hi = wilson_interval(successes, n, confidence)
    return Estimate(successes / n, lo, hi, n)


def json_number(x: float | None) -> float | None:
    """A float for JSON output: rounded to 9 digits, NaN (which JSON lacks) as None."""
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), 9)
