"""``scitdog sensitivity STUDY``: when does nonlinear compliance win? (GitHub issue 21.)

The paper's claim C4: the nonlinear controller gives a smaller knee-load peak *and* a smaller COM
change than every linear controller. A verdict at the configured values says nothing about the
constants the paper does not give; this command asks where in their space the claim holds and
which of them decide it. At every point of the study's parameter space (``studies/*.yaml``:
:mod:`scitdog_cli.config.study`) every controller lands the same way (the protocol: drops from one
height, or jumps matched to one touchdown speed) with each noise seed; the **verdict quantities**
of the point are, per headline metric ``M`` (seed means):

* ``diff_M``: the nonlinear controller's ``M`` minus the best (smallest) linear controller's, in
  ``M``'s unit (negative: nonlinear better); ``rel_M``: that over the best linear value;
* ``c4_margin``: ``max_M rel_M + practical_rel``; C4 holds at the point (``c4`` = 1) when it is
  below 0: the nonlinear controller is smaller by more than ``practical_rel`` (5 %) on every
  headline metric than every linear controller.

Two phases (:mod:`scitdog_cli.analysis.gsa`, SALib):

1. **Morris screening** over every parameter: ``mu*`` (the mean absolute change of a quantity when
   one parameter moves, over its whole range) with a bootstrap interval, and ``sigma``;
2. **Sobol indices** (first and total order, bootstrap intervals) of every verdict quantity over
   the parameters the screening ranks first (``sobol.screen_top``, by the largest ``mu*`` relative
   to the quantity's largest, over the quantities; or ``sobol.parameters``), the others at their
   nominal values; and the **fraction of the space in which C4 holds**, over Saltelli's ``A`` and
   ``B`` points (``2 N`` independent draws of the parameters' distributions), with its exact
   binomial interval; where it holds: its frequency in each third of every parameter's range.

Every run goes through the one executor (:class:`.study_runs.StudyRunner`: batched engine, metrics
in memory, ``--jobs``, ``--executor dask``), stored as it finishes under ``data/studies/NAME/``
(``runs.jsonl``): a killed study picks up where it stopped. The designs are seeded, so a restart
plans the same points; the result is ``data/studies/NAME/sensitivity.json`` and the figures.

The analysis does not depend on the simulator: :func:`run_sensitivity` takes the function that
evaluates points (``evaluate``), and a test runs it on the Ishigami function.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.gsa import (
    conditional_fractions,
    fraction_true,
    morris_design,
    morris_indices,
    sobol_base_rows,
    sobol_design,
    sobol_indices,
)
from ..analysis.study_plots import morris_figure, sobol_figure
from ..config import to_plain
from ..config.results import RESULTS_FILE
from ..config.study import (
    Bases,
    applies_to,
    check_study_project,
    keys_of,
    load_study,
    nominal_of,
    overrides_for,
    protocol_overrides,
    study_experiment,
    value_of,
)
from ..errors import BadInput, did_you_mean
from .study_runs import Job, RunStore, StudyRunner

#: the quantities whose indices a study reports, besides ``diff_M`` per headline metric
C4_MARGIN = "c4_margin"

Evaluate = Callable[[str, list[dict[str, float]], int], list[dict[str, Any]]]


def quantity_names(study) -> list[str]:
    """The verdict quantities Morris and Sobol analyse: ``diff_M`` per headline metric, ``c4_margin``."""
    return [f"diff_{m}" for m in study.metrics] + [C4_MARGIN]


# ----------------------------------------------------------------------- one point
def point_quantities(study, per_controller: dict[str, list[dict | None]]) -> dict[str, Any]:
    """The verdict quantities of one point from each controller's per-seed metrics (module
    docstring), from the seed means; with several seeds also each seed's own (``per_seed``: the
    spread the noise seeds make at one point). A metric a controller lacks on some seed (a failed
    run) makes the point's quantities NaN (the analyses then leave it out and count it)."""
    out = _quantities(study, per_controller)
    failed = [c for c, ms in per_controller.items() if not ms or any(m is None for m in ms)]
    if failed:
        out["failed_controllers"] = failed
    n = min((len(ms) for ms in per_controller.values()), default=0)
    if n >= 2 and not failed:
        each = [_quantities(study, {c: [ms[s]] for c, ms in per_controller.items()}) for s in range(n)]
        out["per_seed"] = {q: [e[q] for e in each] for q in quantity_names(study)}
    return out


def _quantities(study, per_controller: dict[str, list[dict | None]]) -> dict[str, Any]:
    nl, lin = study.controllers.nonlinear, list(study.controllers.linear)
    out: dict[str, Any] = {"best_linear": {}, "nonlinear": {}, "linear_best": {}}
    rels = []
    for M in study.metrics:
        def mean_of(c: str, M: str = M) -> float:
            ms = per_controller.get(c) or []
            v: list[Any] = [(m or {}).get(M) for m in ms]
            if not v or any(x is None or not math.isfinite(float(x)) for x in v):
                return math.nan
            return float(np.mean([float(x) for x in v]))

        a = mean_of(nl)
        lv = {c: mean_of(c) for c in lin}
        finite = {c: v for c, v in lv.items() if math.isfinite(v)}
        best = min(finite, key=lambda c: finite[c]) if len(finite) == len(lin) else None
        b = finite[best] if best else math.nan
        d = a - b
        r = d / abs(b) if b and math.isfinite(b) else math.nan
        out[f"diff_{M}"], out[f"rel_{M}"] = d, r
        out["best_linear"][M], out["nonlinear"][M], out["linear_best"][M] = best, a, b
        rels.append(r)
    margin = max(rels) + float(study.practical_rel) if all(math.isfinite(r) for r in rels) else math.nan
    out[C4_MARGIN] = margin
    out["c4"] = float(margin < 0) if math.isfinite(margin) else math.nan
    return out


def seed_noise_share(q: list[dict], names: list[str], base: np.ndarray) -> dict[str, float]:
    """Per quantity: the share of its variance over the space (the seed means at the ``base``
    points) that the noise seeds make: the mean within-point variance between seeds over the
    number of seeds, over the variance of the seed means (NaN with one seed)."""
    out = {}
    for k in names:
        within = [float(np.var(x["per_seed"][k], ddof=1)) / len(x["per_seed"][k]) for x in q
                  if "per_seed" in x and all(math.isfinite(v) for v in x["per_seed"][k])]
        y = np.asarray([float(q[i].get(k, math.nan)) for i in base], float)
        y = y[np.isfinite(y)]
        tot = float(np.var(y, ddof=1)) if y.size > 1 else math.nan
        out[k] = float(np.mean(within)) / tot if within and tot > 0 else math.nan
    return out


def sim_evaluator(project, study, runner) -> Evaluate:
    """``evaluate(phase, points, seeds)`` on the simulator: every controller of the study at every
    point (the parameter values as overrides), ``seeds`` noise seeds from 0, through ``runner``
    (:class:`.study_runs.StudyRunner`)."""
    fixed = protocol_overrides(study)
    bases = Bases(project, study_experiment(study), fixed)
    ctrls = [study.controllers.nonlinear, *study.controllers.linear]

    def evaluate(phase: str, points: list[dict[str, float]], seeds: int) -> list[dict[str, Any]]:
        jobs = [Job((i, c), c, [*fixed, *overrides_for(study.parameters, values, bases, c, ctrls)],
                    list(range(int(seeds)))) for i, values in enumerate(points) for c in ctrls]
        res = runner.metrics(jobs)
        return [point_quantities(study, {c: res[(i, c)] for c in ctrls}) for i in range(len(points))]

    return evaluate


# ------------------------------------------------------------------------- phases
def _values(study, names: list[str], U: np.ndarray, nominal: dict[str, float]) -> list[dict[str, float]]:
    out = []
    for row in U:
        v = dict(nominal)
        for n, u in zip(names, row, strict=True):
            v[n] = value_of(study.parameters[n], float(u))
        out.append(v)
    return out


def nominal_values(project, study) -> dict[str, float]:
    """Every parameter's nominal value (where it stays when not varied)."""
    if project is None:
        return {n: (float(p.nominal) if p.nominal is not None else math.nan) for n, p in study.parameters.items()}

    bases = Bases(project, study_experiment(study), protocol_overrides(study))
    ctrls = [study.controllers.nonlinear, *study.controllers.linear]
    out = {}
    for n, p in study.parameters.items():
        key = keys_of(p)[0]
        c = applies_to(p, key, bases, ctrls)[0] if key.startswith("controller.") else None
        out[n] = nominal_of(p, bases, c)
    return out


def _points_json(names: list[str], U: np.ndarray, q: list[dict], keep: tuple[str, ...]) -> list[dict]:
    rows = []
    for row, qq in zip(U, q, strict=True):
        d: dict[str, Any] = {"u": [round(float(x), 6) for x in row]}
        d.update({k: qq.get(k) for k in keep if k in qq})
        rows.append(d)
    return rows


def morris_phase(study, names: list[str], evaluate: Evaluate, nominal: dict[str, float], note) -> dict:
    m = study.sensitivity.morris
    U = morris_design(names, m.trajectories, m.levels, study.sensitivity.seed)
    note(f"Morris: {m.trajectories} trajectories x {len(names) + 1} points, {m.seeds} seed(s) each")
    t0 = time.perf_counter()
    q = evaluate("morris", _values(study, names, U, nominal), m.seeds)
    wall = time.perf_counter() - t0
    quants = quantity_names(study)
    ind = {k: morris_indices(names, U, [float(x.get(k, math.nan)) for x in q], m.levels, bootstrap=m.bootstrap,
                             seed=study.sensitivity.seed) for k in quants}
    keep = (*quants, *[f"rel_{M}" for M in study.metrics], "c4", "best_linear")
    return {"names": names, "trajectories": m.trajectories, "levels": m.levels, "seeds": m.seeds,
            "points": len(U), "indices": ind, "wall_s": wall, "samples": _points_json(names, U, q, keep),
            "c4_fraction_grid": _fraction([x.get("c4", math.nan) for x in q])}


def screen(study, morris: dict) -> list[str]:
    """The parameters the Sobol phase varies: ``sobol.parameters``, else the first
    ``sobol.screen_top`` by Morris ``mu*`` relative to each quantity's largest ``mu*`` (the
    largest such share over the quantities), ties in the study's order."""
    so = study.sensitivity.sobol
    if so.parameters:
        return list(so.parameters)
    names = morris["names"]
    score = np.zeros(len(names))
    for ind in morris["indices"].values():
        mu = np.asarray(ind["mu_star"], float)
        top = np.nanmax(mu) if np.any(np.isfinite(mu)) else math.nan
        if math.isfinite(top) and top > 0:
            score = np.maximum(score, np.nan_to_num(mu / top))
    order = sorted(range(len(names)), key=lambda i: (-score[i], i))
    return [names[i] for i in order[: so.screen_top]]


def sobol_phase(study, names: list[str], evaluate: Evaluate, nominal: dict[str, float], note) -> dict:
    so = study.sensitivity.sobol
    U = sobol_design(names, so.base_samples, study.sensitivity.seed)
    note(f"Sobol: {so.base_samples} base samples x {len(names) + 2} = {len(U)} points over {', '.join(names)}, "
         f"{so.seeds} seed(s) each")
    t0 = time.perf_counter()
    q = evaluate("sobol", _values(study, names, U, nominal), so.seeds)
    wall = time.perf_counter() - t0
    quants = quantity_names(study)
    ind = {k: sobol_indices(names, [float(x.get(k, math.nan)) for x in q], bootstrap=so.bootstrap, level=so.level,
                            seed=study.sensitivity.seed) for k in quants}
    base = sobol_base_rows(so.base_samples, len(names))
    c4 = np.asarray([float(x.get("c4", math.nan)) for x in q])
    region = {n: conditional_fractions(U[:, i], list(c4)) for i, n in enumerate(names)}
    keep = (*quants, *[f"rel_{M}" for M in study.metrics], "c4", "best_linear")
    return {"names": names, "base_samples": so.base_samples, "seeds": so.seeds, "points": len(U), "level": so.level,
            "indices": ind, "wall_s": wall, "c4_fraction": _fraction(c4[base], so.level),
            "seed_noise_share": seed_noise_share(q, quants, base),
            "c4_fraction_all_points": _fraction(c4, so.level), "c4_by_parameter_third": region,
            "samples": _points_json(names, U, q, keep)}


def _fraction(flags, level: float = 0.95) -> dict:
    return fraction_true(list(flags), level)


def run_sensitivity(study, evaluate: Evaluate, *, project=None, phases: tuple[str, ...] = ("morris", "sobol"),
                    note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Morris screening, then Sobol indices and the C4 fraction (module docstring), with
    ``evaluate`` evaluating the points (:func:`sim_evaluator` on the simulator). Returns the
    result (JSON-ready)."""
    say = note or (lambda s: None)
    names = list(study.parameters)
    nominal = nominal_values(project, study)
    out: dict[str, Any] = {"study": study.name, "metrics": list(study.metrics), "quantities": quantity_names(study),
                           "practical_rel": float(study.practical_rel),
                           "controllers": {"nonlinear": study.controllers.nonlinear,
                                           "linear": list(study.controllers.linear)},
                           "parameters": {n: _param_json(p, nominal[n]) for n, p in study.parameters.items()}}
    morris = morris_phase(study, names, evaluate, nominal, say) if "morris" in phases or not study.sensitivity.sobol.parameters else None
    if morris is not None:
        out["morris"] = morris
    if "sobol" in phases:
        sel = screen(study, morris) if morris is not None else list(study.sensitivity.sobol.parameters)
        say(f"screened: {', '.join(sel)}")
        out["sobol"] = sobol_phase(study, sel, evaluate, nominal, say)
    return out


def _param_json(p, nominal: float) -> dict:
    return {"key": keys_of(p), "mode": p.mode, "distribution": p.distribution,
            "range": list(p.range) if p.range is not None else None, "choices": list(p.choices),
            "nominal": nominal, "unit": p.unit, "source": p.source, "note": p.note,
            "controllers": list(p.controllers)}


# ----------------------------------------------------------------------- the command
def study_path(project, name: str) -> Path:
    """A study file: a path, or a name in the project's ``studies/`` (``impact_unknowns``)."""
    p = Path(name)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise BadInput(f"{name}: no such study file (expected a YAML file of kind study)")
        return p
    d = Path(project.root) / "studies"

    files = {q.stem: q for q in sorted(d.glob("*.yaml")) if q.name != RESULTS_FILE.name}   # the results file is no study
    if name not in files:
        raise BadInput(f"unknown study {name!r}{did_you_mean(name, files)}; available: {', '.join(files) or 'none'} "
                       f"(in {d}), or a path to a YAML file")
    return files[name]


def load(project, name: str):
    """The validated study (structure, cross-field checks, against the project) and its file."""
    path = study_path(project, name)
    s = load_study(path)
    check_study_project(s, project, str(path))
    return s, path


def study_dir(project, study, out_dir: Path | None = None) -> Path:
    return Path(out_dir) if out_dir else project.data_dir / "studies" / study.name


def sensitivity(project, name: str, *, out_dir: Path | None = None, fresh: bool = False, jobs: int = 2,
                executor: str = "local", scheduler: str | None = None, batch: int | None = None, threads: int | None = None,
                logs: bool = False, figures: bool = True, phases: tuple[str, ...] = ("morris", "sobol"),
                progress: bool = False, note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``scitdog sensitivity``: the study ``name`` on the simulator, stored and resumable under
    ``data/studies/NAME/`` (``out_dir``); returns the result, also written to ``sensitivity.json``."""
    study, path = load(project, name)
    d = study_dir(project, study, out_dir)
    d.mkdir(parents=True, exist_ok=True)
    store = RunStore(d / "runs.jsonl")
    say = note or (lambda s: None)
    if fresh:
        store.clear()
    elif len(store):
        say(f"{len(store)} runs stored in {store.path}: reusing them (--fresh to start over)")
    runner = StudyRunner(project, study_experiment(study), store, protocol=study.protocol, jobs=jobs,
                         executor=executor, scheduler=scheduler, batch=batch, threads=threads, logs=logs,
                         progress=progress, note=say)
    t0 = time.perf_counter()
    res = run_sensitivity(study, sim_evaluator(project, study, runner), project=project, phases=phases, note=say)
    res["file"] = str(path)
    res["protocol"] = _protocol_json(study)
    res["execution"] = {**runner.stats.to_dict(), "total_wall_s": time.perf_counter() - t0, "jobs": jobs,
                        "executor": executor, "batch": runner.batch, "threads": threads, "logs": logs,
                        "store": str(store.path)}
    if figures:
        fig_dir = d / "figures"
        res["figures"] = []
        if "morris" in res:
            res["figures"].append(str(morris_figure(res, fig_dir / f"{study.name}_morris.png")))
        if "sobol" in res:
            res["figures"].append(str(sobol_figure(res, fig_dir / f"{study.name}_sobol.png")))
    (d / "sensitivity.json").write_text(json.dumps(jsonable(res), indent=1) + "\n")
    res["result_file"] = str(d / "sensitivity.json")
    return res


def _protocol_json(study) -> dict:
    return to_plain(study.protocol)


def jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x
