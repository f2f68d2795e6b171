"""Two-objective Pareto fronts (both minimised): non-dominated sets, the hypervolume, and how
one front compares with another (which of its points the other dominates, and where along the
first objective it reaches lower values of the second).

The hypervolume of a set of points against a reference point ``r`` is the area of the region
that some point dominates and that dominates ``r``; points not better than ``r`` in both
objectives add nothing. For two objectives it is the sum of rectangles under the sorted front.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def _arr(points) -> np.ndarray:
    a = np.asarray(points, float).reshape(-1, 2)
    return a


def nondominated(points) -> np.ndarray:
    """Indices of the points no other point dominates (both objectives minimised; rows with a
    non-finite value are never on the front; of duplicates, the first), sorted by objective 1."""
    a = _arr(points)
    ok = np.nonzero(np.all(np.isfinite(a), axis=1))[0]
    order = ok[np.lexsort((a[ok, 1], a[ok, 0]))]       # by f1, then f2
    front: list[int] = []
    best2 = math.inf
    for i in order:
        if a[i, 1] < best2:
            front.append(int(i))
            best2 = a[i, 1]
    return np.asarray(front, int)


def hypervolume_2d(points, ref: Sequence[float]) -> float:
    """The hypervolume (area) the points dominate up to the reference point ``ref``."""
    a = _arr(points)
    r1, r2 = float(ref[0]), float(ref[1])
    a = a[np.all(np.isfinite(a), axis=1) & (a[:, 0] < r1) & (a[:, 1] < r2)]
    if not len(a):
        return 0.0
    f = a[nondominated(a)]
    x = np.append(f[:, 0], r1)
    return float(np.sum((x[1:] - x[:-1]) * (r2 - f[:, 1])))


def attainment(front, x: float) -> float:
    """The lowest objective 2 a front reaches at objective 1 <= ``x`` (inf if none)."""
    a = _arr(front)
    m = a[:, 0] <= x
    return float(np.min(a[m, 1])) if m.any() else math.inf


def dominated_by(a, b) -> np.ndarray:
    """For each point of ``b``: whether some point of ``a`` dominates it (<= in both, < in one)."""
    A, B = _arr(a), _arr(b)
    out = np.zeros(len(B), bool)
    for i, q in enumerate(B):
        le = np.all(A <= q, axis=1) & np.any(A < q, axis=1)
        out[i] = bool(le.any())
    return out


def compare_fronts(a, b, rel: float = 0.05, grid: int = 200) -> dict:
    """How front ``a`` compares with front ``b`` (each a set of (f1, f2) points, minimised).

    ``a_dominates_b``: the fraction of ``b``'s front points that some point of ``a`` dominates
    (and ``b_dominates_a``); ``a_dominates_all``: every point of ``b`` is dominated. Where:
    along objective 1 over the range both fronts cover, the intervals where ``a``'s attainment
    (the lowest f2 at f1 <= x) is below ``(1 - rel)`` times ``b``'s (``a_better``), and the other
    way round (``b_better``); ``rel`` is the practical difference.
    """
    A, B = _arr(a), _arr(b)
    fa, fb = A[nondominated(A)], B[nondominated(B)]
    out: dict = {"a_points": int(len(fa)), "b_points": int(len(fb)), "rel": float(rel)}
    if not len(fa) or not len(fb):
        return {**out, "a_dominates_b": math.nan, "b_dominates_a": math.nan, "a_dominates_all": False,
                "b_dominates_all": False, "a_better": [], "b_better": [], "x_range": [math.nan, math.nan]}
    da, db = dominated_by(fa, fb), dominated_by(fb, fa)
    out.update(a_dominates_b=float(np.mean(da)), b_dominates_a=float(np.mean(db)),
               a_dominates_all=bool(np.all(da)), b_dominates_all=bool(np.all(db)))
    x0 = max(float(fa[0, 0]), float(fb[0, 0]))                 # where both fronts have a point
    x1 = max(float(fa[-1, 0]), float(fb[-1, 0]))
    xs = np.linspace(x0, x1, grid) if x1 > x0 else np.array([x0])
    ya = np.array([attainment(fa, x) for x in xs])
    yb = np.array([attainment(fb, x) for x in xs])
    out["x_range"] = [x0, x1]
    out["a_better"] = _runs(xs, ya < (1.0 - rel) * yb)
    out["b_better"] = _runs(xs, yb < (1.0 - rel) * ya)
    return out


def _runs(xs: np.ndarray, mask: np.ndarray) -> list[list[float]]:
    """The [x_start, x_end] intervals where ``mask`` holds."""
    out: list[list[float]] = []
    start = None
    prev = float(xs[0]) if len(xs) else math.nan
    for x, m in zip(xs, mask, strict=True):
        if m and start is None:
            start = float(x)
        if not m and start is not None:
            out.append([start, float(prev)])
            start = None
        prev = x
    if start is not None:
        out.append([start, float(xs[-1])])
    return out
