"""Student's t distribution and the t tests of the reports, in plain Python and numpy.

scipy.stats costs about 0.6 s to import, more than a whole `amps experiment`; the few functions
the reports need are small. The t distribution's tail comes from the regularized incomplete beta
function by its continued fraction (Lentz's method), accurate to ~1e-14 relative (tests compare
with scipy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-16
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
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


def betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(ln) * _betacf(a, b, x) / a
    return 1.0 - math.exp(ln) * _betacf(b, a, 1.0 - x) / b


def t_sf2(t: float, df: float) -> float:
    """Two-sided tail probability P(|T| >= |t|) of Student's t with `df` degrees of freedom."""
    if math.isnan(t) or math.isnan(df):
        return float("nan")
    if math.isinf(t):
        return 0.0
    return betainc(df / 2.0, 0.5, df / (df + t * t))


def t_ppf(q: float, df: float) -> float:
    """The q-quantile of Student's t (q in (0, 1)), by bisection on the tail."""
    if not 0.0 < q < 1.0:
        raise ValueError(f"quantile must be in (0, 1), got {q}")
    if q == 0.5:
        return 0.0
    tail = 2.0 * min(q, 1.0 - q)  # two-sided tail of |t|
    lo, hi = 0.0, 1.0
    while t_sf2(hi, df) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_sf2(mid, df) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    t = 0.5 * (lo + hi)
    return t if q > 0.5 else -t


@dataclass(frozen=True)
class TTest:
    """A two-sample t test of a against b."""

    increase_pct: float
    """Percent increase of the mean of a over b, relative to |mean b|."""
    t: float
    df: float
    p: float
    """Two-sided p value."""


def _increase(a: np.ndarray, b: np.ndarray) -> float:
    mb = b.mean()
    return float((a.mean() - mb) / abs(mb) * 100.0) if mb != 0 else float("nan")


def welch(a: Sequence[float], b: Sequence[float]) -> TTest:
    """Welch's unequal-variance t test, with the Welch-Satterthwaite degrees of freedom."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se2 = va + vb
    t = float((a.mean() - b.mean()) / math.sqrt(se2)) if se2 > 0 else float("nan")
    df = float(se2 ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))) if se2 > 0 else float("nan")
    return TTest(increase_pct=_increase(a, b), t=t, df=df, p=t_sf2(t, df))


def ci95(values: np.ndarray) -> np.ndarray:
    """Half-width of the 95% confidence interval of the mean over axis 0 (t distribution); 0 for one run."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    if n < 2:
        return np.zeros(values.shape[1:])
    return t_ppf(0.975, n - 1) * values.std(axis=0, ddof=1) / np.sqrt(n)


def student(a: Sequence[float], b: Sequence[float]) -> TTest:
    """Student's two-sample t test with pooled variance, df = n_a + n_b - 2 (the study's t(8))."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    df = len(a) + len(b) - 2
    pooled = ((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / df if df > 0 else float("nan")
    se = math.sqrt(pooled * (1 / len(a) + 1 / len(b))) if pooled == pooled else float("nan")
    t = float((a.mean() - b.mean()) / se) if se > 0 else float("nan")
    return TTest(increase_pct=_increase(a, b), t=t, df=float(df), p=t_sf2(t, df))
