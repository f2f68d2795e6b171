"""Compare controllers side by side: plan the runs, reuse matching logs, run the rest, tabulate.

``scitdog compare linear nonlinear`` expands controller names and groups for one experiment
(``--experiment``, default ``impact``) and the experiment type's conditions (impact: every push
peak of ``compare_peaks_N``, the paper's 200, 500, 800 N; drop: every height; spring: with and
without wire compensation) through the one planner (:mod:`.plan`), runs or reuses the logs
through the one executor (:mod:`.executor`), reads every row back from its log, and prints the
type's table. Arguments can also be MCAP files (simulation or hardware), which are read as
they are. ``--seeds N`` makes it a study (:mod:`.study`): intervals and paired differences.

Reuse: a run's identity is the hash of its resolved config (experiment after overrides,
controller spec, robot, seed, duration), stored as ``config_hash`` in each log's ``scitdog.run``
metadata; :func:`.plan.config_hash_for` computes it without running (a test keeps the two
equal). Code changes are *not* part of the hash: use ``--fresh`` after changing controller or
plant code.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..analysis.plots import fig_study
from ..analysis.tables import make_console, unique_in_order
from ..engine.replay import compute_metrics, load_log, log_params
from ..engine.run import log_view
from ..engine.verdict import results_md_of, verdict
from ..errors import BadInput, ScitdogError
from ..registry import experiment_type
from .executor import DEFAULT_BATCH, Outcome, execute
from .plan import RunRequest, make_request, plan, seed_list
from .run_table import print_every_run
from .study import MATCH_TARGETS, fmt_interval, match_push_peak, summarize


# --------------------------------------------------------------------------------- rows
def row_from_log(path: Path, *, reused: bool | None = None, request: RunRequest | None = None,
                 wall_s: float | None = None, want_series: bool = True) -> dict[str, Any]:
    """A comparison row from a log (metrics recomputed from it, as replay does) and plot series."""
    loaded = load_log(path)
    run = loaded.run
    meta = run.metadata.get("scitdog.run", {})
    view = log_view(run)
    metrics, crit, merr = compute_metrics(run)
    variant = meta.get("variant", "")
    params = log_params(view.experiment, variant)
    controller = meta.get("controller", "")
    label = controller + ("" if not variant else f" ({variant})")
    row: dict[str, Any] = {
        "experiment": meta.get("experiment", ""), "type": meta.get("experiment_type", ""),
        "controller": controller, "variant": variant, "label": label, "params": params,
        "metrics": metrics, "criteria": crit,
        "passed": all(c["pass"] for c in crit.values()) if not merr else False,
        "log": str(Path(path).resolve()), "config_hash": meta.get("config_hash", ""),
        "code_version": meta.get("code_version", ""), "duration_s": float(meta.get("duration_s", "nan")),
        "reused": reused, "salvaged": bool(run.salvaged), "controller_config": view.controller,
        "seed": int(meta.get("seed", "0") or 0),
    }
    if request is not None:
        for k, v in request.params:          # e.g. the matched jump height a peak was chosen for
            row["params"].setdefault(k, v)
    if wall_s is not None:
        row["wall_s"] = round(wall_s, 3)
    if merr:
        row["metrics_error"] = merr
    row["verdict"] = verdict(view, metrics, crit, results_md=results_md_of(None), metrics_error=merr)
    if request is not None and request.config_hash and row["config_hash"] != request.config_hash:
        row["warning"] = f"log config hash {row['config_hash']} != planned {request.config_hash}"
    if want_series:
        try:
            row["_series"] = experiment_type(row["type"]).series(view, metrics, label, controller)
        except (KeyError, IndexError, ValueError):
            row["_series"] = None
    return row


def error_row(o: Outcome) -> dict[str, Any]:
    r = o.request
    return {"experiment": r.experiment, "type": r.exp_type, "controller": r.controller or "none",
            "variant": "" if r.wire_comp is None else ("wire-comp" if r.wire_comp else "no-wire-comp"),
            "label": r.base_label, "params": r.params_dict, "metrics": {}, "criteria": {}, "passed": False,
            "log": None, "config_hash": r.config_hash, "reused": False, "error": o.error,
            "seed": r.seed if r.seed is not None else 0}


def public_row(row: dict) -> dict:
    return {k: v for k, v in row.items() if not k.startswith("_")}


# ------------------------------------------------------------------------------ figures
def write_figures(exp_type: str, rows: list[dict], fig_dir: Path, prefix: str = "") -> list[Path]:
    """The experiment type's comparison figures for ``rows`` (those with plot series)."""
    ok = [r for r in rows if r.get("_series") is not None]
    if not ok:
        return []
    return experiment_type(exp_type).figures(ok, Path(fig_dir), prefix or exp_type)


def print_tables(result: dict, console=None, *, wide: bool = False, columns: str | None = None) -> None:
    """The type's side-by-side table (like the paper's figures' content), then per-run details
    (:func:`.run_table.print_every_run`: fitted to the terminal, ``wide``/``columns``); a study
    prints its interval tables instead."""
    con = console or wide_console()
    rows = result["rows"]
    etype = result["type"]
    if "study" in result:
        print_study(result, con)
        return
    try:
        et = experiment_type(etype)
    except KeyError:
        et = None
    if et is not None:
        et.print_table(result, con)
    print_every_run(result, con, wide=wide, columns=columns)
    for r in rows:
        if r.get("log"):
            con.print(f"  log: {r['log']}" + (" (reused)" if r.get("reused") else ""), style="dim")
    for f in result.get("figures", []):
        con.print(f"  figure: {f}", style="dim")


def print_study(result: dict, con) -> None:
    """Study tables: mean [95 % interval] per controller and condition, then paired differences."""
    from rich.markup import escape
    from rich.table import Table

    st = result["study"]
    groups = st["groups"]
    conds = unique_in_order(g["condition"] for g in groups)
    ctrls = unique_in_order(g["controller"] for g in groups)
    cell = {(g["controller"], g["condition"]): g for g in groups}
    n_seeds = len(st.get("seeds", []))
    try:
        et = experiment_type(result["type"])
    except KeyError:
        et = None
    landing = bool(et is not None and et.landing)
    if et is not None and et.study_table:
        keys = [k for k in et.study_table if any(k[0] in g["metrics"] for g in groups)]
    else:
        keys = [(k, k, 1.0, "") for k in sorted({k for g in groups for k in g["metrics"]})[:6]]
    mj = result.get("matched")
    if mj:
        t = Table(title=escape(f"matched {mj['metric']} = {mj['target']:g} {mj['unit']}: the push peak found per "
                               "controller (first seed)"))
        for col in ("controller", "peak [N]", f"{mj['metric']} [{mj['unit']}]", f"within {mj['tolerance']}", "runs"):
            t.add_column(col)
        for c, v in mj["controllers"].items():
            t.add_row(c, f"{v['peak_N']:g}", f"{v['value']:.4g}", "yes" if v["converged"] else "[red]no[/]",
                      str(v["iterations"]))
        con.print(t)
    for key, title, sc, unit in keys:
        t = Table(title=escape(f"{title} [{unit}]: mean [95 % interval] over {n_seeds} seeds"))
        t.add_column("controller", no_wrap=True)
        for c in conds:
            t.add_column(c, justify="right")
        for c in ctrls:
            vals = []
            for cond in conds:
                g = cell.get((c, cond))
                if g is None:
                    vals.append("-")
                elif g["runs"] == 0:
                    vals.append("[red]failed[/]")
                elif g["flights"] == 0 and landing:
                    vals.append("no flight")
                else:
                    txt = fmt_interval(g["metrics"].get(key), sc)
                    if g["flights"] < g["runs"] and landing:
                        txt += f" ({g['flights']}/{g['runs']} flights)"
                    if g["failed"]:
                        txt += f" [red]({g['failed']} failed)[/]"
                    vals.append(escape(txt))
            t.add_row(c, *vals)
        con.print(t)
    if st["paired"]:
        ref = st["reference"]
        t = Table(title=escape(f"paired differences, {ref} minus each controller, same seed: mean [95 % interval] "
                               "(relative to the other's mean); PASS = smaller with 95 % confidence by more than "
                               "5 %, FAIL = larger or within 5 % (intervals over noise seeds only)"))
        t.add_column("metric")
        t.add_column(f"{ref} minus", no_wrap=True)
        for c in conds:
            t.add_column(c, justify="right")
        pkeys = [(k, sc, unit) for k, _, sc, unit in keys[:3]]
        for key, sc, unit in pkeys:
            others = [p["b"] for p in st["paired"] if p["condition"] == conds[0]] or \
                     sorted({p["b"] for p in st["paired"]})
            for b in others:
                vals = []
                for cond in conds:
                    p = next((p for p in st["paired"] if p["condition"] == cond and p["b"] == b), None)
                    d = (p or {}).get("metrics", {}).get(key)
                    if not d or not d.get("n"):
                        vals.append("-")
                        continue
                    v = d.get("verdict", d.get("verdict_smaller", ""))
                    colour = {"PASS": "green", "FAIL": "red"}.get(v, "yellow")
                    rel = d.get("rel", math.nan)
                    rtxt = f" ({100 * rel:+.0f} %)" if isinstance(rel, float) and math.isfinite(rel) else ""
                    vals.append(escape(fmt_interval(d, sc) + rtxt) + f" [{colour}]{v}[/]")
                t.add_row(f"{key} [{unit}]", b, *vals)
        con.print(t)
    failed = [r for r in result["rows"] if r.get("error")]
    con.print(f"  {len(result['rows'])} runs ({len(failed)} failed); logs in "
              f"{Path(result['rows'][0]['log']).parent if result['rows'] and result['rows'][0].get('log') else '-'}",
              style="dim")
    for r in failed[:10]:
        con.print(f"  [red]failed[/] {escape(r['label'])} seed {r.get('seed')}: {escape(str(r['error']))}")
    for f in result.get("figures", []):
        con.print(f"  figure: {f}", style="dim")


def wide_console():
    """A rich console for stdout: ``$COLUMNS`` or the terminal wide; 200 columns into a pipe."""
    return make_console()


# -------------------------------------------------------------------------------- main
def split_args(args: list[str]) -> tuple[list[str], list[Path]]:
    """Controller/group names vs MCAP files among the positional arguments."""
    names, files = [], []
    for a in args:
        p = Path(a)
        if a.endswith(".mcap") or (p.exists() and p.is_file()):
            if not p.exists():
                raise BadInput(f"{a}: no such file (expected a scitdog run log, .mcap)")
            files.append(p)
        else:
            names.append(a)
    return names, files


def compare(project, args: list[str], *, experiment: str | None = None, peaks=None, overrides=(),
            out_dir: Path | None = None, fig_dir: Path | None = None, figures: bool = True, reuse: bool = True,
            jobs: int = 2, ci: bool = False, seed: int | None = None, progress: bool = True, quiet: bool = False,
            seeds: int | None = None, match: tuple[str, float] | None = None, reference: str | None = None,
            executor: str = "local", scheduler: str | None = None, batch: int | None = None, threads: int | None = None,
            note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Plan, run (or reuse) and tabulate a comparison; with ``seeds`` a study with intervals.

    ``match``: impact only, ``(kind, target)`` with a kind of :data:`study.MATCH_TARGETS`
    (``touchdown_speed`` m/s, ``jump`` m): first find each controller's push peak for that
    touchdown speed or jump height (first-seed runs, :func:`study.match_push_peak`), then compare
    at those peaks. ``batch``, ``threads``:
    the executor's batched engine (default :data:`.executor.DEFAULT_BATCH` robots per process;
    1 = one process per run).
    """
    bkw: dict[str, Any] = {"batch": DEFAULT_BATCH if batch is None else max(1, int(batch)), "threads": threads}

    names, files = split_args(list(args))
    rows: list[dict] = []
    file_rows = [row_from_log(f, reused=True) for f in files]
    types = {r["type"] for r in file_rows}
    if len(types) > 1:
        raise ScitdogError(f"the files are from different experiment types ({', '.join(sorted(types))})")
    exp_name = experiment or (file_rows[0]["experiment"] if file_rows else "impact")
    if file_rows and experiment:
        e, _ = project.experiment(experiment)
        if e.type not in types:
            raise ScitdogError(f"the files are {types.pop()} logs, not {e.type} ({experiment})")
    runs_dir = Path(out_dir) if out_dir else project.data_dir / "runs"
    outcomes: list[Outcome] = []
    matched = None
    if match is not None:
        kind, target = match[0], float(match[1])
        metric, pkey, unit, tol, relative = MATCH_TARGETS[kind]
        flag = "--match-" + kind.replace("_", "-")
        exp, _ = project.experiment(exp_name, list(overrides))
        push = experiment_type(exp.type).push_key
        if push is None:
            raise ScitdogError(f"{flag} needs an experiment with a push to tune (impact), not {exp.name} ({exp.type})")
        hi = 1.0 if kind == "jump" else 10.0
        if not (0.0 < target < hi):
            raise ScitdogError(f"{flag}: expected a value in (0, {hi:g}) {unit}, got {target:g}")
        ctrls = project.resolve_controllers(list(names) if names else list(exp.controllers), exp.type)
        base = [ov for ov in overrides if ov[0] != push]
        s0 = seed_list(exp, seed, seeds)[0]

        def run_batch(peaks_by: dict[str, float]) -> dict[str, float]:
            reqs = [make_request(project, exp_name, c, [*base, (push, p)], ci=ci, seed=s0)
                    for c, p in peaks_by.items()]
            outs = execute(project, reqs, runs_dir, reuse=reuse, jobs=jobs, progress=progress, quiet=quiet,
                           executor=executor, scheduler=scheduler, **bkw)
            res = {}
            for c, o in zip(peaks_by, outs, strict=True):
                if o.log is not None:
                    res[c] = row_from_log(o.log, want_series=False)["metrics"].get(metric, math.nan)
            return res

        tol_abs = tol * target if relative else tol
        tol_txt = f"{100 * tol:g} %" if relative else f"{tol * 1e3:g} mm"
        if note:
            note(f"matching {metric} = {target:g} {unit}: searching each controller's push peak")
        found = match_push_peak(run_batch, ctrls, target, tol=tol_abs)
        if note:
            note("matched peaks: " + ", ".join(f"{c} {v['peak_N']:g} N ({metric} {v['value']:.4g}"
                                                + ("" if v["converged"] else f", NOT within {tol_txt}") + ")"
                                                for c, v in found.items()))
        matched = {"kind": kind, "metric": metric, "target": target, "unit": unit, "tolerance": tol_txt,
                   "controllers": found}
        reqs = plan(project, exp_name, ctrls, base, ci=ci, seed=seed, seeds=seeds,
                    peak_by_controller={c: v["peak_N"] for c, v in found.items()},
                    extra_params={pkey: target})
        outcomes = execute(project, reqs, runs_dir, reuse=reuse, jobs=jobs, progress=progress, quiet=quiet, note=note,
                           executor=executor, scheduler=scheduler, **bkw)
    elif names or not file_rows:
        reqs = plan(project, exp_name, names, list(overrides), compare=True, given=peaks, ci=ci, seed=seed,
                    seeds=seeds)
        outcomes = execute(project, reqs, runs_dir, reuse=reuse, jobs=jobs, progress=progress, quiet=quiet, note=note,
                           executor=executor, scheduler=scheduler, **bkw)
    first_seed = min((o.request.seed for o in outcomes if o.request.seed is not None), default=None)
    all_seeds = bool(getattr(experiment_type(project.experiment(exp_name)[0].type), "series_over_seeds", False))
    for o in outcomes:
        if o.log is None:
            rows.append(error_row(o))
        else:
            # figures show one seed, or a band over the seeds (the landing types)
            series = not seeds or all_seeds or o.request.seed == first_seed
            rows.append(row_from_log(o.log, reused=o.reused, request=o.request, wall_s=o.wall_s, want_series=series))
    rows = file_rows + rows
    e_type = rows[0]["type"] if rows else ""
    if not e_type:
        e_type = project.experiment(exp_name)[0].type
    fig_paths: list[Path] = []
    if figures and rows:
        fig_paths = write_figures(e_type, rows, Path(fig_dir) if fig_dir else
                                  project.data_dir / "reports" / "compare" / Path(exp_name).stem)
    result: dict[str, Any] = {"experiment": Path(exp_name).stem, "type": e_type, "rows": rows,
              "figures": [str(p) for p in fig_paths],
              "failed_runs": sum(1 for r in rows if r.get("error"))}
    if seeds or matched is not None or len({r.get("seed") for r in rows}) > 1:
        result["study"] = summarize(rows, reference=reference)
        result["study"]["seeds"] = sorted({int(r.get("seed", 0)) for r in rows})
        if figures and experiment_type(e_type).study:
            d = Path(fig_dir) if fig_dir else project.data_dir / "reports" / "compare" / Path(exp_name).stem
            name = f"{Path(exp_name).stem}_study" + (f"_matched_{matched['kind']}" if matched is not None else "") \
                + ".png"
            et = experiment_type(e_type)
            # the type's own study metrics (unknown ground: knee loads); else the landing's
            keys: dict[str, Any] = \
                {"keys": tuple((k, f"{title} [{unit}]", sc) for k, title, sc, unit in et.study_table[:2])} \
                if et.study_table else {}
            result["figures"].append(str(fig_study(result["study"], d / name, **keys)))
    if matched is not None:
        result["matched"] = matched
    return result
