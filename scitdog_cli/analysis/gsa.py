"""Global sensitivity analysis on the unit cube, with SALib: Morris screening and Sobol indices.

Every study parameter is sampled as its quantile ``u`` in [0, 1] (the study maps ``u`` to a
value through the parameter's distribution: :func:`scitdog_cli.config.study.value_of`), so the
designs and the analyses here see ``d`` independent uniform inputs on [0, 1]. Sobol indices are
invariant under that monotone map (they are properties of the output's variance under the
inputs' distributions); Morris' elementary effects are per unit of ``u``, i.e. the output change
over a parameter's whole range.

* Morris (SALib ``sample.morris`` / ``analyze.morris``): ``r`` trajectories of ``d + 1`` points on a
  ``levels``-level grid; ``mu*`` (mean absolute elementary effect) with a bootstrap interval
  over the trajectories, ``sigma`` (their spread: interactions or non-linearity).
* Sobol (SALib ``sample.sobol`` / ``analyze.sobol``, first and total order): Saltelli's design of
  ``N (d + 2)`` points, in blocks of ``d + 2`` rows per base sample ``j``: ``A_j``, ``AB_j^(1)`` ...
  ``AB_j^(d)``, ``B_j``; first-order ``S1`` and total-order ``ST`` with bootstrap intervals
  (half-widths at ``level``).

A point whose output is not finite (a failed run) takes out its whole trajectory (Morris) or
block (Sobol): the estimators need the design's structure, so the analysis uses fewer
trajectories or base samples and says how many.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def unit_problem(names: Sequence[str]) -> dict:
    """SALib's problem for ``names`` on the unit cube."""
    return {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}


def morris_design(names: Sequence[str], trajectories: int, levels: int, seed: int) -> np.ndarray:
    """``trajectories * (d + 1)`` points in [0, 1]^d, trajectory by trajectory."""
    from SALib.sample import morris

    return np.asarray(morris.sample(unit_problem(names), int(trajectories), num_levels=int(levels), seed=int(seed)),
                      float)


def sobol_design(names: Sequence[str], base_samples: int, seed: int) -> np.ndarray:
    """Saltelli's ``N (d + 2)`` points (first and total order), block by block (module docstring)."""
    from SALib.sample import sobol

    return np.asarray(sobol.sample(unit_problem(names), int(base_samples), calc_second_order=False, scramble=True,
                                   seed=int(seed)), float)


def sobol_base_rows(base_samples: int, d: int) -> np.ndarray:
    """Row indices of the ``A`` and ``B`` points of Saltelli's design: ``2 N`` independent points
    of the input distribution (the ``AB`` rows repeat their columns)."""
    blk = d + 2
    j = np.arange(int(base_samples)) * blk
    return np.sort(np.concatenate([j, j + blk - 1]))


def _finite_groups(y: np.ndarray, size: int) -> np.ndarray:
    g = y.reshape(-1, size)
    return np.all(np.isfinite(g), axis=1)


def morris_indices(names: Sequence[str], X: np.ndarray, y: Sequence[float], levels: int, *, bootstrap: int = 1000,
                   level: float = 0.95, seed: int = 0) -> dict:
    """Morris' ``mu*`` (with its bootstrap interval half-width ``mu_star_conf``), ``mu`` and
    ``sigma`` per parameter, over the trajectories whose outputs are all finite."""
    from SALib.analyze import morris

    d = len(names)
    yv = np.asarray(y, float)
    ok = _finite_groups(yv, d + 1)
    out = {"names": list(names), "trajectories": int(ok.size), "trajectories_used": int(ok.sum())}
    if ok.sum() < 2:
        nan = [math.nan] * d
        return {**out, "mu_star": nan, "mu_star_conf": nan, "mu": nan, "sigma": nan}
    rows = np.repeat(ok, d + 1)
    r = morris.analyze(unit_problem(names), np.asarray(X, float)[rows], yv[rows], num_resamples=int(bootstrap),
                       conf_level=float(level), num_levels=int(levels), seed=int(seed))
    return {**out, **{k: [float(v) for v in np.asarray(r[k], float)] for k in ("mu_star", "mu_star_conf", "mu", "sigma")}}


def sobol_indices(names: Sequence[str], y: Sequence[float], *, bootstrap: int = 1000, level: float = 0.95,
                  seed: int = 0) -> dict:
    """First-order ``S1`` and total-order ``ST`` with their bootstrap interval half-widths
    (``S1_conf``, ``ST_conf`` at ``level``), over the base samples whose block is all finite.
    Also the output's mean and variance over the ``A``/``B`` points."""
    from SALib.analyze import sobol

    d = len(names)
    yv = np.asarray(y, float)
    ok = _finite_groups(yv, d + 2)
    out: dict = {"names": list(names), "base_samples": int(ok.size), "base_samples_used": int(ok.sum()),
                 "level": float(level)}
    nan = [math.nan] * d
    if ok.sum() < 2:
        return {**out, "S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan, "mean": math.nan, "var": math.nan}
    yy = yv[np.repeat(ok, d + 2)]
    base = yy.reshape(-1, d + 2)[:, [0, d + 1]].ravel()
    out.update(mean=float(np.mean(base)), var=float(np.var(base, ddof=1)))
    if not np.var(base) > 0:          # a constant output: no variance to apportion
        return {**out, "S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan}
    r = sobol.analyze(unit_problem(names), yy, calc_second_order=False, num_resamples=int(bootstrap),
                      conf_level=float(level), seed=int(seed))
    return {**out, **{k: [float(v) for v in np.asarray(r[k], float)] for k in ("S1", "S1_conf", "ST", "ST_conf")}}


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial proportion ``k / n``."""
    from scipy.stats import beta

    if n <= 0:
        return math.nan, math.nan
    a = 1.0 - float(level)
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def fraction_true(flags: Sequence[float], level: float = 0.95) -> dict:
    """How often a 0/1 flag is 1 among its finite values, with the Clopper-Pearson interval."""
    f = np.asarray(flags, float)
    f = f[np.isfinite(f)]
    k, n = int(np.sum(f > 0.5)), int(f.size)
    lo, hi = clopper_pearson(k, n, level)
    return {"fraction": k / n if n else math.nan, "lo": lo, "hi": hi, "k": k, "n": n, "level": float(level),
            "undecided": int(np.asarray(flags, float).size - n)}


def conditional_fractions(u: np.ndarray, flags: Sequence[float], bins: int = 3) -> list[dict]:
    """The flag's frequency in each of ``bins`` equal slices of one parameter's quantile ``u``
    (where in its range the flag holds), with counts."""
    f = np.asarray(flags, float)
    uu = np.asarray(u, float)
    out = []
    for b in range(bins):
        lo, hi = b / bins, (b + 1) / bins
        m = (uu >= lo) & ((uu < hi) if b < bins - 1 else (uu <= hi)) & np.isfinite(f)
        k, n = int(np.sum(f[m] > 0.5)), int(m.sum())
        out.append({"u_lo": lo, "u_hi": hi, "k": k, "n": n, "fraction": k / n if n else math.nan})
    return out
