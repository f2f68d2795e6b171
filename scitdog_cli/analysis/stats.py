"""Study statistics: means with Student-t confidence intervals, paired differences, verdicts.

A study runs every controller and condition with several noise seeds. A metric's value per
seed is one sample; its mean gets a two-sided confidence interval from the t distribution
with n - 1 degrees of freedom (``scipy.stats.t``). Two controllers run with the same seed meet
the same sensor noise, so their difference is taken per seed (a paired comparison), which
removes the noise the two runs share.

NaN samples (e.g. a metric that a run without a flight phase does not have) are left out and
the count says how many remained.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"


@dataclass(frozen=True)
class Interval:
    """Mean of ``n`` samples with its ``level`` confidence interval ``[lo, hi]`` and the sample std."""

    mean: float
    lo: float
    hi: float
    n: int
    sd: float
    level: float = 0.95

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)


def mean_ci(values: Iterable[float], level: float = 0.95) -> Interval:
    """Mean and two-sided t interval ``mean -+ t_{(1+level)/2, n-1} s / sqrt(n)`` of the finite values.

    One sample: the interval is the point itself widened to +-inf (nothing is known about the
    spread); none: all NaN.
    """
    from scipy.stats import t as student_t

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    n = int(x.size)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, math.nan, level)
    m = float(np.mean(x))
    if n == 1:
        return Interval(m, -math.inf, math.inf, 1, math.nan, level)
    sd = float(np.std(x, ddof=1))
    h = float(student_t.ppf(0.5 + 0.5 * level, n - 1)) * sd / math.sqrt(n)
    return Interval(m, m - h, m + h, n, sd, level)


def paired_difference(a: Mapping[int, float], b: Mapping[int, float], level: float = 0.95) -> Interval:
    """Interval of the mean of ``a[s] - b[s]`` over the seeds ``s`` both have (finite values only)."""
    common = sorted(set(a) & set(b))
    d = [a[s] - b[s] for s in common
         if a[s] is not None and b[s] is not None and math.isfinite(a[s]) and math.isfinite(b[s])]
    return mean_ci(d, level)


def verdict_less(diff: Interval) -> str:
    """Is the first quantity smaller? PASS if the whole interval of (first - second) is below 0,
    FAIL if it is above 0, INCONCLUSIVE if it contains 0 (or there are fewer than 2 samples)."""
    if diff.n < 2 or not (math.isfinite(diff.lo) and math.isfinite(diff.hi)):
        return INCONCLUSIVE
    if diff.hi < 0.0:
        return PASS
    if diff.lo > 0.0:
        return FAIL
    return INCONCLUSIVE


#: the smallest relative difference that counts as a practical one in a verdict (5 %)
PRACTICAL_REL = 0.05


def verdict_smaller_by(diff: Interval, ref_mean: float, rel: float = PRACTICAL_REL) -> tuple[str, str]:
    """Is the first quantity smaller by a difference that matters? ``diff`` is the paired
    difference (first - second), ``ref_mean`` the second's mean, ``rel`` the practical threshold
    as a fraction of ``|ref_mean|`` (``delta = rel |ref_mean|``):

    * PASS: the interval lies below 0 *and* the mean difference is at most ``-delta``;
    * FAIL: the interval lies above 0 (larger), or inside ``(-delta, delta)`` (no difference that
      matters, with confidence);
    * INCONCLUSIVE otherwise (the interval holds 0 without excluding a practical difference, a
      significant difference smaller than ``delta`` whose interval reaches past it, or fewer than
      2 samples).

    Returns ``(verdict, reason)``; the reason says which case decided."""
    if diff.n < 2 or not (math.isfinite(diff.lo) and math.isfinite(diff.hi) and math.isfinite(ref_mean)):
        return INCONCLUSIVE, "fewer than 2 paired samples"
    delta = rel * abs(ref_mean)
    pct = f"{100 * rel:g} %"
    if diff.hi < 0.0 and diff.mean <= -delta:
        return PASS, f"smaller by more than {pct}"
    if diff.lo > 0.0:
        return FAIL, "larger"
    if -delta < diff.lo and diff.hi < delta:
        return FAIL, f"no difference beyond {pct}"
    if diff.hi < 0.0:
        return INCONCLUSIVE, f"smaller, but by less than {pct}"
    return INCONCLUSIVE, "the interval holds 0"


def combine_all(verdicts: Iterable[str]) -> str:
    """A claim that must hold against every competitor: FAIL if any fails, PASS if all pass."""
    v = list(verdicts)
    if not v:
        return INCONCLUSIVE
    if FAIL in v:
        return FAIL
    if all(x == PASS for x in v):
        return PASS
    return INCONCLUSIVE
