"""``scitdog design STUDY``: the controller families compared fairly, under one evaluation budget.

The paper compares one nonlinear controller with four linear ones at hand-picked gains. A fair
question is whether the *family* of nonlinear schedules reaches landings that no constant gain
reaches: each family (the study's ``design.families``: the linear controller over (K_vs, K_d),
the nonlinear one over its schedules' constants) gets the same number of evaluations
(``budget`` trials) of the same multi-objective search (optuna: NSGA-II or TPE) minimising the
study's headline metrics (the knee-load peak and the COM drop) at the study's equal landing
(drops from one height), every trial with the same noise seeds (paired).

The search is stored in SQLite (``--storage sqlite:///data/studies/NAME.db``, one optuna study
per family, ``NAME:FAMILY``): a killed search resumes where it stopped (its unfinished trials are
evaluated and told, from the stored runs when they finished), and the storage can be browsed with
optuna-dashboard (``optuna-dashboard sqlite:///data/studies/NAME.db``; not a dependency). The
runs themselves are stored by config hash as every study's are (:mod:`.study_runs`).

Reported: each family's Pareto front (of the trials' seed means), its hypervolume against a
common reference point (default: 1.1 x the worst value any of the paper's five controllers
reaches, per metric; so the area counts designs at least as good as the paper's worst), the
hypervolume per seed (each seed's values of every trial) with a t interval over the seeds, the
paired difference, whether and where the nonlinear front dominates the linear one
(:func:`scitdog_cli.analysis.pareto.compare_fronts`), and the paper's controllers at the same
landing and seeds. :func:`run_design` takes the evaluation function, so a test recovers the known
front of a synthetic problem with the same search.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.pareto import compare_fronts, hypervolume_2d, nondominated
from ..analysis.stats import mean_ci, paired_difference
from ..analysis.study_plots import pareto_figure
from ..config import to_plain
from ..config.study import Bases, overrides_for, protocol_overrides, study_experiment
from ..errors import ConfigError
from .sensitivity import jsonable, load, study_dir
from .study_runs import Job, RunStore, StudyRunner

#: items evaluated together: (family, parameter values); the answer per item: one objective
#: vector per seed, or None (a failed run)
EvaluateDesign = Callable[[list[tuple[str, dict[str, float]]], int], list[list[list[float]] | None]]


def _optuna():
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _sampler(design, k: int):
    optuna = _optuna()
    if design.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=int(design.seed) + k)
    return optuna.samplers.NSGAIISampler(population_size=int(design.population), seed=int(design.seed) + k)


def _suggest(trial, name: str, p) -> float:
    if p.distribution == "choice":
        return float(trial.suggest_categorical(name, [float(c) for c in p.choices]))
    lo, hi = (float(x) for x in p.range)
    if p.distribution == "integer":
        return float(trial.suggest_int(name, int(round(lo)), int(round(hi))))
    return float(trial.suggest_float(name, lo, hi, log=p.distribution == "loguniform"))


def default_storage(project, study) -> str:
    d = project.data_dir / "studies"
    d.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{(d / f'{study.name}.db').as_posix()}"


def open_storage(storage: Any):
    """An optuna storage: a URL (``sqlite:///path.db``: the file's directory created, the
    database in WAL mode with normal synchronisation, which halves the cost of optuna's many
    small commits and keeps every committed trial through a killed process), or a storage object
    as it is (tests: ``optuna.storages.InMemoryStorage()``)."""
    if not isinstance(storage, str):
        return storage
    optuna = _optuna()
    if not storage.startswith("sqlite:///"):
        return optuna.storages.RDBStorage(storage)
    import sqlite3

    path = Path(storage[len("sqlite:///"):]).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)

    def connect():
        c = sqlite3.connect(str(path), timeout=60.0)
        c.execute("PRAGMA journal_mode=WAL")
        c.execute("PRAGMA synchronous=NORMAL")
        return c

    return optuna.storages.RDBStorage(storage, engine_kwargs={"creator": connect})


def run_design(study, evaluate: EvaluateDesign, storage: Any, *, note: Callable[[str], None] | None = None) -> dict:
    """The search (module docstring) until every family has ``budget`` finished trials; returns
    per family its finished trials (number, parameters, values = seed means, state).
    ``storage``: an optuna storage URL or object (:func:`open_storage`)."""
    optuna = _optuna()
    from optuna.trial import TrialState

    say = note or (lambda s: None)
    design = study.design
    fams = list(design.families)
    storage = open_storage(storage)
    studies = {f: optuna.create_study(study_name=f"{study.name}:{f}", storage=storage,
                                      directions=["minimize"] * len(study.metrics), sampler=_sampler(design, k),
                                      load_if_exists=True) for k, f in enumerate(fams)}
    seeds = int(design.seeds)

    def tell(items: list[tuple[str, Any, dict]]) -> None:
        res = evaluate([(f, v) for f, _, v in items], seeds) if items else []
        for (f, t, _), per_seed in zip(items, res, strict=True):
            if per_seed is None:
                studies[f].tell(t, state=TrialState.FAIL)
            else:
                studies[f].tell(t, values=[float(np.mean([s[i] for s in per_seed])) for i in range(len(study.metrics))])

    stale = [(f, t.number, dict(t.params)) for f in fams for t in studies[f].get_trials(deepcopy=False)
             if t.state == TrialState.RUNNING]
    if stale:
        say(f"resuming: {len(stale)} unfinished trials of the last search evaluated first")
        tell(stale)
    gen = 0
    while True:
        items = []
        for f in fams:
            done = len([t for t in studies[f].get_trials(deepcopy=False)
                        if t.state in (TrialState.COMPLETE, TrialState.FAIL)])
            n = min(int(design.population), int(design.budget) - done)
            for _ in range(max(0, n)):
                t = studies[f].ask()
                vals = {name: _suggest(t, name, p) for name, p in design.families[f].parameters.items()}
                items.append((f, t, vals))
        if not items:
            break
        gen += 1
        say(f"design: batch {gen}, {len(items)} trials ({', '.join(f'{f} {sum(1 for x in items if x[0] == f)}' for f in fams)})")
        tell(items)
    out = {}
    for f in fams:
        trials = []
        for t in studies[f].get_trials(deepcopy=False):
            if t.state not in (TrialState.COMPLETE, TrialState.FAIL):
                continue
            trials.append({"number": t.number, "params": dict(t.params), "state": t.state.name,
                           "values": list(t.values) if t.state == TrialState.COMPLETE else None})
        out[f] = trials[: int(design.budget)]
    return out


def _hv_interval(per_seed_points: list[np.ndarray], ref) -> dict:
    hv = [hypervolume_2d(p, ref) for p in per_seed_points]
    iv = mean_ci(hv)
    return {"per_seed": hv, **iv.to_dict()}


def analyse(study, trials: dict[str, list[dict]], per_seed: dict[str, dict[int, list[list[float]] | None]],
            paper: dict[str, list[list[float]] | None] | None = None) -> dict[str, Any]:
    """Fronts, hypervolumes (of the seed means; per seed with a t interval; the paired
    difference), dominance, the paper's controllers (module docstring).

    ``trials``: per family its finished trials (:func:`run_design`); ``per_seed``: per family and
    trial number the per-seed objective vectors; ``paper``: per paper controller its per-seed
    objective vectors."""
    design = study.design
    paper = paper or {}
    paper_means = {c: (np.mean(np.asarray(v, float), axis=0).tolist() if v else None) for c, v in paper.items()}
    if design.reference_point:
        ref = [float(x) for x in design.reference_point]
        ref_from = "the study's design.reference_point"
    else:
        pts = [v for v in paper_means.values() if v is not None]
        if not pts:
            pts = [t["values"] for f in trials.values() for t in f if t.get("values")]
        ref = (1.1 * np.max(np.asarray(pts, float), axis=0)).tolist() if pts else [math.nan, math.nan]
        ref_from = "1.1 x the worst value of the paper's controllers, per metric" if paper_means else \
            "1.1 x the worst trial value, per metric"
    seeds = int(design.seeds)
    fam_out: dict[str, Any] = {}
    hv_seed: dict[str, dict[int, float]] = {}
    for f, ts in trials.items():
        ok = [t for t in ts if t.get("values")]
        vals = np.asarray([t["values"] for t in ok], float).reshape(-1, len(study.metrics))
        idx = nondominated(vals) if len(vals) else np.zeros(0, int)
        per = [np.asarray([ps[s] for t in ok if (ps := per_seed[f].get(t["number"])) is not None], float).reshape(-1, 2)
               for s in range(seeds)]
        hv = _hv_interval(per, ref)
        hv_seed[f] = dict(enumerate(hv["per_seed"]))
        fam_out[f] = {
            "controller": design.families[f].controller, "trials": ts, "completed": len(ok),
            "failed": sum(1 for t in ts if t["state"] == "FAIL"),
            "front": vals[idx].tolist(), "front_params": [ok[i]["params"] for i in idx],
            "front_trials": [ok[i]["number"] for i in idx],
            "hypervolume": hypervolume_2d(vals, ref) if len(vals) else 0.0, "hypervolume_per_seed": hv,
        }
    out: dict[str, Any] = {"study": study.name, "metrics": list(study.metrics), "budget": int(design.budget),
                           "sampler": design.sampler, "population": int(design.population), "seeds": seeds,
                           "reference_point": ref, "reference_from": ref_from, "families": fam_out,
                           "paper_controllers": {c: {"values": m, "per_seed": paper.get(c)}
                                                 for c, m in paper_means.items()}}
    fams = list(fam_out)
    if len(fams) == 2:
        a, b = ("nonlinear", "linear") if set(fams) == {"nonlinear", "linear"} else (fams[0], fams[1])
        d = paired_difference(hv_seed[a], hv_seed[b])
        cmp = compare_fronts(fam_out[a]["front"], fam_out[b]["front"], rel=float(study.practical_rel))
        out["comparison"] = {"a": a, "b": b, "hypervolume_difference": d.to_dict(), **cmp}
        out["comparison"]["per_seed"] = []
        for s in range(seeds):
            pa = [v[s] for t in fam_out[a]["trials"] if (v := per_seed[a].get(t["number"]))]
            pb = [v[s] for t in fam_out[b]["trials"] if (v := per_seed[b].get(t["number"]))]
            cs = compare_fronts(pa, pb, rel=float(study.practical_rel))
            out["comparison"]["per_seed"].append({k: cs[k] for k in ("a_dominates_b", "b_dominates_a",
                                                                      "a_dominates_all", "b_dominates_all")})
    if fams:
        for c, m in paper_means.items():
            if m is None:
                continue
            out["paper_controllers"][c]["dominated_by"] = {
                f: bool(any(all(x <= y for x, y in zip(p, m, strict=True)) and any(x < y for x, y in zip(p, m, strict=True))
                            for p in fam_out[f]["front"])) for f in fams}
    return out


# ----------------------------------------------------------------------- the command
def design(project, name: str, *, storage: str | None = None, out_dir: Path | None = None, fresh: bool = False,
           jobs: int = 2, executor: str = "local", scheduler: str | None = None, batch: int | None = None,
           threads: int | None = None, logs: bool = False, figures: bool = True, progress: bool = False,
           note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``scitdog design``: the study's families searched on the simulator (module docstring);
    the result also goes to ``data/studies/NAME/design.json``."""
    study, path = load(project, name)
    if len(study.design.families) < 1:
        raise ConfigError(str(path), "design.families", "expected at least one family to search")
    if len(study.metrics) != 2:
        raise ConfigError(str(path), "metrics", f"expected 2 metrics for the design's fronts, got {len(study.metrics)}")
    say = note or (lambda s: None)
    d = study_dir(project, study, out_dir)
    d.mkdir(parents=True, exist_ok=True)
    store = RunStore(d / "runs.jsonl")
    storage = storage or default_storage(project, study)
    if fresh:
        store.clear()
        _delete_studies(storage, study)
    runner = StudyRunner(project, study_experiment(study), store, protocol=study.protocol, jobs=jobs, executor=executor,
                         scheduler=scheduler, batch=batch, threads=threads, logs=logs, progress=progress, note=say)
    fixed = protocol_overrides(study)
    bases = Bases(project, study_experiment(study), fixed)
    seeds = list(range(int(study.design.seeds)))

    def jobs_of(items):
        out = []
        for i, (f, vals) in enumerate(items):
            fam = study.design.families[f]
            ov = overrides_for(fam.parameters, vals, bases, fam.controller, [fam.controller])
            out.append(Job(i, fam.controller, [*fixed, *ov], seeds))
        return out

    def objectives(ms: list[dict | None]) -> list[list[float]] | None:
        if not ms or any(m is None for m in ms):
            return None
        v: list[list[Any]] = [[(m or {}).get(k) for k in study.metrics] for m in ms]
        if any(x is None or not math.isfinite(float(x)) for row in v for x in row):
            return None
        return [[float(x) for x in row] for row in v]

    def evaluate(items, n_seeds):
        res = runner.metrics(jobs_of(items))
        return [objectives(res[i]) for i in range(len(items))]

    t0 = time.perf_counter()
    trials = run_design(study, evaluate, storage, note=say)
    per_seed: dict[str, dict[int, list[list[float]] | None]] = {}
    for f, ts in trials.items():
        ok = [t for t in ts if t["state"] == "COMPLETE"]
        vals = evaluate([(f, {k: float(v) for k, v in t["params"].items()}) for t in ok], len(seeds))
        per_seed[f] = {t["number"]: v for t, v in zip(ok, vals, strict=True)}
    paper_names = [study.controllers.nonlinear, *study.controllers.linear]
    res = runner.metrics([Job(c, c, list(fixed), seeds) for c in paper_names])
    paper = {c: objectives(res[c]) for c in paper_names}
    out = analyse(study, trials, per_seed, paper)
    out.update(file=str(path), storage=storage, protocol=_protocol(study),
               execution={**runner.stats.to_dict(), "total_wall_s": time.perf_counter() - t0, "jobs": jobs,
                          "executor": executor, "batch": runner.batch, "threads": threads, "store": str(store.path)},
               dashboard=f"optuna-dashboard {storage}")
    if figures:
        out["figures"] = [str(pareto_figure(out, d / "figures" / f"{study.name}_pareto.png"))]
    (d / "design.json").write_text(json.dumps(jsonable(out), indent=1) + "\n")
    out["result_file"] = str(d / "design.json")
    return out


def _protocol(study) -> dict:
    return to_plain(study.protocol)


def _delete_studies(storage: str, study) -> None:
    optuna = _optuna()
    st = open_storage(storage)
    for f in study.design.families:
        try:
            optuna.delete_study(study_name=f"{study.name}:{f}", storage=st)
        except KeyError:
            pass
