"""``scitdog bench`` and ``scitdog sweep`` (GitHub issue 6: speed)."""
from __future__ import annotations

import time
from pathlib import Path

import click

from ..analysis.tables import fmt_value, metric_header, metric_unit, print_fitted
from ..engine.warmup import warmup
from ..model.kernel_cache import kernels_cached
from ..studies.bench import SLOTS, bench, bench_logs, bench_study, bench_sweep, machine_info
from ..studies.sweep import DEFAULT_X, DEFAULT_Y, pareto_plot, parse_grid, run_sweep
from .common import console, emit_json, executor_options, load_project, parse_overrides, warn_doc_versions


@click.command("bench")
@click.option("--experiment", "-e", "experiments", multiple=True,
              help="experiment to benchmark (repeatable); default: every simulation experiment")
@click.option("--controller", "-c", help="controller (default: the experiment's first)")
@click.option("--seconds", type=float, help="simulated seconds per run (default: the experiment's duration_s)")
@click.option("--peak", type=float, help="impact: peak force of the push in N (sets inputs.peak_N)")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="override a value (as for `scitdog run`)")
@click.option("--repeat", type=click.IntRange(1, 50), default=3, show_default=True,
              help="timed runs of each kind; the best is reported (the machine is shared and noisy)")
@click.option("--sweep", "sweep_n", type=click.IntRange(1, 4096), metavar="N",
              help="instead: the aggregate physics steps/s of an N-point impact sweep through the batched engine "
                   "(all cores, metrics in memory) against bare mj_step on one core (sweep_vs_raw_core)")
@click.option("--jobs", "-j", "jobs", type=click.IntRange(1, 64), help="--sweep: worker processes (default: CPUs)")
@click.option("--threads", type=click.IntRange(1, 64), default=None,
              help="--sweep/--study: threads per worker process (default: as the executor lays them out: "
                   "threads in one process for compiled runs, else a process per core)")
@click.option("--lockstep", is_flag=True,
              help="--sweep: tick every robot of a thread in lockstep (default: one robot's run after the other)")
@click.option("--logs", "logs_mode", is_flag=True,
              help="instead: one impact run's log size and write cost per tick under each chunk compression "
                   "($SCITDOG_LOG_COMPRESSION: lz4, zstd:1, zstd:3, none) and without /inner")
@click.option("--study", "study_n", type=click.IntRange(1, 100_000), metavar="N", is_flag=False, flag_value=500,
              help="instead: N runs (500 without a value) of studies/impact_unknowns.yaml's protocol as "
                   "`scitdog sensitivity` runs them: runs per second and a 2,000-run study's projected time")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def bench_cmd(experiments, controller, seconds, peak, sets, repeat, sweep_n, jobs, threads, lockstep, logs_mode,
              study_n, as_json):
    """Throughput of the whole stack against bare MuJoCo, and where the time goes.

    For each experiment: simulated seconds per wall second with logging, without logging and
    of raw mj_step on the same model for the same number of physics steps; their ratios
    (stack_vs_raw = with logging / raw: 1.0 would be free control and logging); the per-tick
    cost of the firmware inner loop, the physics, the outer loop and logging from one
    instrumented run; peak memory.

    With --sweep N instead: an N-point impact sweep (constant k_vs over 500-1500 N/m on the
    base controller, -c) through the batched engine on --jobs processes x --threads threads,
    metrics from memory, no logs; its aggregate physics steps/s against bare mj_step on one
    core (sweep_vs_raw_core), memory per robot, and mujoco.rollout's physics-alone ceiling.

    With --study [N] instead: N runs (default 500) of the parameter study's drop protocol
    through the executor as `scitdog sensitivity` runs them; runs per wall and CPU second and
    the projected time of a 2,000-run study.
    """
    if seconds is not None and not seconds > 0:
        raise click.BadParameter("must be > 0", param_hint="--seconds")
    ov = parse_overrides(sets, peak)
    project = load_project(ov)
    say = None if as_json else (lambda m: click.echo(m, err=True))
    warn_doc_versions(project.root / "docs" / "BENCHMARKS.md")
    if study_n is not None:
        _bench_study(project, study_n, jobs, threads, as_json, say)
        return
    if sweep_n is not None:
        _bench_sweep(project, sweep_n, jobs, threads, seconds, ov, repeat, controller, experiments, as_json, say,
                     lockstep)
        return
    if logs_mode:
        lres = bench_logs(project, experiment=experiments[0] if experiments else "impact",
                          controller=controller or "nonlinear", repeat=repeat, progress=say)
        if as_json:
            emit_json(lres)
        else:
            print_bench_logs(lres)
        return
    res = bench(project, list(experiments) or None, controller=controller, seconds=seconds, overrides=ov,
                repeat=repeat, progress=say)
    if as_json:
        emit_json(res)
        return
    print_bench(res, repeat)


def print_bench_logs(res: dict, con=None) -> None:
    """``scitdog bench --logs``: size and write cost per tick of each compression setting."""
    con = con or console()
    rows = res["settings"]
    labels = [r["compression"] + "".join(f", {k}={v}" for k, v in r["overrides"]) for r in rows]
    cols = [("size [MB]", [fmt_value(r["size_MB"]) for r in rows]),
            (f"vs {res['default']} [x smaller]", [fmt_value(r["size_vs_default"]) for r in rows]),
            ("write, mean [us/tick]", [fmt_value(r["logging_us_per_tick_mean"]) for r in rows]),
            (f"write vs {res['default']} [-]", [fmt_value(r["cost_vs_default"]) for r in rows]),
            ("write, median [us/tick]", [fmt_value(r["logging_us_per_tick_median"]) for r in rows]),
            ("run [s]", [fmt_value(r["run_wall_s"]) for r in rows])]
    print_fitted(con, f"{res['experiment']} / {res['controller']}: one run's log (best of {res['repeat']})",
                 "compression", labels, cols)
    raw = rows[0]["message_MB_by_topic"]
    con.print("message bytes before compression: " + ", ".join(f"{t} {v:.2f} MB" for t, v in
                                                                sorted(raw.items(), key=lambda kv: -kv[1]) if v >= 0.01),
              style="dim", highlight=False)
    con.print(f"every channel's messages in one zstd -19 frame: {res['zstd19_whole_streams_MB']:.2f} MB "
              f"({res['zstd19_whole_streams_vs_default']:.2f} x smaller than {res['default']}): zstd's best on these "
              "signals, beyond any chunked setting", style="dim", highlight=False)


def print_bench(res: dict, repeat: int, con=None, *, wide: bool = False) -> None:
    """``scitdog bench``'s tables, fitted to the terminal: throughput per experiment, then the
    per-tick cost of each part (one row per experiment, one column per part, microseconds)."""
    con = con or console()
    m = res["machine"]
    con.print(f"machine: {m['nproc']} CPUs, {m['cpu']}; Python {m['python']}, numpy {m['numpy']}, "
              f"MuJoCo {m['mujoco']}", highlight=False)
    exps = res["experiments"]
    labels = [f"{r['experiment']}\n({r['controller']})" for r in exps]
    cols = [("simulated [s]", [f"{r['sim_seconds']:.3g}" for r in exps]),
            ("with log [s/s]", [f"{r['stack_logging']['sim_s_per_wall_s']:.2f}" for r in exps]),
            ("no log [s/s]", [f"{r['stack_no_logging']['sim_s_per_wall_s']:.2f}" for r in exps]),
            ("raw mj_step [s/s]", [f"{r['raw_mj_step']['sim_s_per_wall_s']:.2f}" for r in exps]),
            ("with log / raw [-]", [f"{r['stack_vs_raw']:.3f}" for r in exps]),
            ("no log / raw [-]", [f"{r['ratios']['no_logging_vs_raw']:.3f}" for r in exps]),
            ("peak RSS [MB]", [f"{r['memory']['maxrss_MB']:.0f}" for r in exps])]
    print_fitted(con, f"throughput: simulated s per wall s (best of {repeat})", "experiment (controller)", labels,
                 cols, wide=wide)
    cols = [(f"{s} [us]", [f"{fmt_value(r['per_tick']['median_us'][s])} ({fmt_value(r['per_tick']['mean_us'][s])})"
                           for r in exps]) for s in SLOTS]
    print_fitted(con, "cost per 1 kHz tick: median (mean) of the instrumented run, microseconds",
                 "experiment (controller)", labels, cols, wide=wide,
                 notes=("inner_loop = the 5 firmware ticks, physics = the 5 MuJoCo steps; peak RSS: resident set "
                        "size of the process; the instrumented run ticks in Python (timing each part needs the "
                        "ticks apart: no compiled segments), the throughput runs tick in compiled segments where "
                        "the run allows",))
    con.print(f"stack_vs_raw (impact): {res['stack_vs_raw']}  target {res['target_stack_vs_raw']}; "
              f"without logging {res.get('no_logging_vs_raw')}  target {res.get('target_no_logging_vs_raw')}",
              style="bold")


def _bench_study(project, n, jobs, threads, as_json, say):
    """``scitdog bench --study N``: a parameter study's runs per second."""
    res = bench_study(project, n, jobs=jobs, threads=threads, progress=say)
    if as_json:
        emit_json({"machine": machine_info(), "study": res})
        return
    click.echo(f"{res['runs']} {res['experiment']} runs of the {res['study']} study ({', '.join(res['controllers'])}), "
               f"{res['processes']} processes x {res['threads']} threads, {res['failed']} failed: "
               f"{res['wall_s']:.1f} s, {res['runs_per_s']:.2f} runs/s, {res['runs_per_cpu_s']:.2f} runs per CPU s "
               f"(load average {res['load_average'][0]})")
    click.echo(f"a {res['projected_runs']}-run study: {res['projected_min']:.1f} min at this rate "
               f"(target {res['target_min']:g} min)")


def _bench_sweep(project, n, jobs, threads, seconds, ov, repeat, controller, experiments, as_json, say, lockstep):
    """``scitdog bench --sweep N``: the batched engine's aggregate throughput."""
    exp = experiments[0] if experiments else "impact"
    res = bench_sweep(project, n, jobs=jobs, threads=threads, seconds=seconds, overrides=ov, repeat=repeat,
                      base=controller or "linear-hs-ld", experiment=exp, lockstep=lockstep, progress=say)
    out = {"machine": machine_info(), "sweep_vs_raw_core": res["sweep_vs_raw_core"],
           "target_sweep_vs_raw_core": res["target_sweep_vs_raw_core"],
           "per_cpu_s_vs_raw_core": res["per_cpu_s_vs_raw_core"],
           "target_per_cpu_s_vs_raw_core": res["target_per_cpu_s_vs_raw_core"],
           "ceiling_vs_raw_core": res.get("raw_all_cores_vs_raw_core"), "sweep": res}
    if as_json:
        emit_json(out)
        return
    m = out["machine"]
    click.echo(f"machine: {m['nproc']} CPUs, {m['cpu']}; MuJoCo {m['mujoco']}")
    click.echo(f"{res['points']}-point {res['experiment']} sweep, {res['processes']} processes x {res['threads']} "
               f"threads (robots per batch {res['robots_per_batch']}, failed {res['failed']}): "
               f"{res['physics_steps']} physics steps in {res['wall_s']:.2f} s = {res['physics_steps_per_s']:.0f}/s")
    click.echo(f"bare mj_step, one core: {res['raw_mj_step_core_steps_per_s']:.0f}/s")
    mem = res["memory"]
    click.echo(f"memory per robot: {mem['per_robot_MB']} MB (batch peak RSS {mem['batch_rss_peak_MB']} MB)")
    ro = res.get("rollout_physics_only")
    if ro:
        click.echo(f"mujoco.rollout, physics alone, {ro['robots']} robots on {ro['nthread']} threads: "
                   f"{ro['vs_raw_core_5_per_call']:.2f} x one core (5 steps per call), "
                   f"{ro['vs_raw_core_1_per_call']:.2f} x (1 step per call)")
    click.echo(f"ticking alone (without each process's start and builds, {res['wall_s'] - res['ticking_s']:.2f} s): "
               f"{res['ticking_vs_raw_core']} x one core")
    ceiling = out["ceiling_vs_raw_core"]
    click.echo(f"sweep_vs_raw_core: {out['sweep_vs_raw_core']}  target {out['target_sweep_vs_raw_core']}"
               + (f"  (ceiling: bare mj_step on every core, {ceiling} x one core)" if ceiling is not None else ""))
    click.echo(f"per_cpu_s_vs_raw_core: {out['per_cpu_s_vs_raw_core']}  target {out['target_per_cpu_s_vs_raw_core']}")


@click.command("sweep")
@click.argument("experiment")
@click.option("--grid", "grids", multiple=True, required=True, metavar="NAME=START:STOP:NUM",
              help="a grid axis (repeatable): k_vs, k_d (constant gains) or any --set key; "
                   "START:STOP:NUM (inclusive) or V1,V2,...")
@click.option("--base", default="linear-hs-ld", show_default=True, help="controller whose gains are overridden")
@click.option("--peak", type=float, help="impact: peak force of the push in N (sets inputs.peak_N)")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="override a value for every run")
@click.option("--jobs", "-j", "jobs", type=click.IntRange(1, 64), default=2, show_default=True,
              help="parallel runs (local executor)")
@click.option("--workers", "jobs", type=click.IntRange(1, 64), hidden=True, help="old name of --jobs")
@executor_options
@click.option("--ci", is_flag=True, help="use the experiment's shortened ci_duration_s")
@click.option("--keep-logs", is_flag=True, help="keep every run's MCAP (default: metrics only)")
@click.option("--named", "named", multiple=True,
              help="named controllers to mark on the plot (default: the paper's for this experiment); "
                   "--named none for none")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="directory for the plot/logs (default data/sweeps)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def sweep_cmd(experiment, grids, base, peak, sets, jobs, executor, scheduler, batch, threads, ci, keep_logs, named,
              out_dir, as_json):
    """Run EXPERIMENT over a grid of controller gains on every core; table and Pareto plot.

    Example: scitdog sweep impact --grid k_vs=500:1000:6 --grid k_d=50:150:5 --ci
    """
    grid = [parse_grid(g) for g in grids]
    ov = parse_overrides(sets, peak)
    project = load_project(ov)
    named_list = None if not named else ([] if list(named) == ["none"] else list(named))

    def say(m):
        click.echo(m, err=True)

    res = run_sweep(project, experiment, grid, base=base, overrides=ov, ci=ci, jobs=jobs, executor=executor,
                    scheduler=scheduler, batch=batch, threads=threads,
                    keep_logs=keep_logs, out_dir=Path(out_dir) if out_dir else None, named=named_list,
                    progress=say)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    plot = pareto_plot(res, Path(res["out_root"]) / f"{stamp}_{experiment}_pareto.png")
    keys = [DEFAULT_X, DEFAULT_Y, "touchdown_speed_mps", "com_dip_below_stand_m", "landing_settle_time_s", "upright"]
    if as_json:
        emit_json({"experiment": res["experiment"], "base": res["base"], "ci": res["ci"], "workers": res["workers"],
                   "executor": res["executor"], "batch": res["batch"], "threads": res["threads"],
                   "grid": res["grid"], "plot": str(plot) if plot else None, "log_dir": res["log_dir"],
                   "aggregate": res["aggregate"],
                   "points": [p.to_dict() for p in res["points"]],
                   "named": [p.to_dict() for p in res["named"]],
                   "pareto": [p.label for p in res["pareto"]]})
        return

    con = console()
    print_sweep_table(res, keys, con, ci=ci)
    a = res["aggregate"]
    con.print(f"{a['runs']} runs, {a['physics_steps']} physics steps in {a['wall_s']:.1f} s on {res['workers']} "
              f"workers (batches of up to {res['batch']} robots): {a['physics_steps_per_s']:.0f} physics steps/s "
              "aggregate "
              f"({a['sim_s_per_wall_s']:.2f} simulated s per wall s)")
    if plot:
        con.print(f"Pareto plot: {plot}")
    if res["log_dir"]:
        con.print(f"logs: {res['log_dir']}")


#: units of the grid names that set a gain schedule (studies/sweep.py GAIN_KEYS)
GRID_UNITS = {"k_vs": "N/m", "k_d": "N s/m"}


def grid_header(name: str) -> str:
    """A grid axis with its unit: ``k_vs [N/m]``, ``inputs.peak_N [N]``."""
    unit = GRID_UNITS.get(name) or metric_unit(name.rsplit(".", 1)[-1])
    return metric_header(name, unit)


def print_sweep_table(res: dict, keys: list[str], con, *, ci: bool = False, wide: bool = False) -> None:
    """The sweep's table fitted to the terminal: one row per grid point and named controller,
    the grid values and metrics with units, the Pareto mark."""
    names = list(res["grid"])
    pts = list(res["points"]) + list(res["named"])
    show = [k for k in keys if any(k in p.metrics for p in pts)] or sorted({k for p in res["points"]
                                                                             for k in p.metrics})[:5]
    index = [str(i + 1) for i in range(len(res["points"]))] + [p.label for p in res["named"]]
    cols = [(grid_header(n), [f"{p.params[n]:g}" if n in p.params and not p.named else "" for p in pts])
            for n in names]
    cols += [(metric_header(k), [fmt_value(p.metrics.get(k)) for p in pts]) for k in keys if k in show]
    marks = ["FAILED" if p.error else ("*" if p.pareto else "") for p in res["points"]]
    marks += [("= grid " + p.reused_from if p.reused_from else "") + (" FAILED" if p.error else "")
              for p in res["named"]]
    cols.append(("Pareto", marks))
    print_fitted(con, f"{res['experiment']}: sweep of {res['base']} ({len(res['points'])} points"
                      f"{', ci durations' if ci else ''})", "point", index, cols, wide=wide,
                 notes=("Pareto: * = on the front of the two metrics the plot shows (both minimised); = grid: the "
                        "named controller is that grid point",))


@click.command("warmup")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def warmup_cmd(as_json):
    """Compile the numba kernels now, so that no run waits for them.

    The first run on a machine otherwise compiles them on the way (~20 s on 2 cores, said on
    stderr); they are cached on disk for every later run (numba cache=True). Runs a few ticks
    of impact, pi_torque, spring_characteristic and trot without a log.
    """
    project = load_project()
    was = kernels_cached()
    res = warmup(project, None if as_json else (lambda m: click.echo(m, err=True)))
    res["cached_before"] = was
    if as_json:
        emit_json(res)
    elif res["compilations"]:
        click.echo(f"{res['compilations']} kernel compilations in {res['compile_s']:.1f} s ({res['wall_s']:.1f} s "
                   "with the runs); every later run loads them from the cache")
    else:
        click.echo(f"every kernel was in the cache already ({res['wall_s']:.1f} s for the warm-up runs)")
