"""``scitdog bench`` and ``scitdog sweep`` (GitHub issue 6: speed)."""
from __future__ import annotations

import time
from pathlib import Path

import click

from .cli import emit_json, executor_options, load_project, main, parse_overrides, warn_doc_versions


@main.command("bench")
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
@click.option("--threads", type=click.IntRange(1, 64), default=1, show_default=True,
              help="--sweep: threads per worker process")
@click.option("--lockstep", is_flag=True,
              help="--sweep: tick every robot of a thread in lockstep (default: one robot's run after the other)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def bench_cmd(experiments, controller, seconds, peak, sets, repeat, sweep_n, jobs, threads, lockstep, as_json):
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
    """
    from .runner.bench import bench

    if seconds is not None and not seconds > 0:
        raise click.BadParameter("must be > 0", param_hint="--seconds")
    ov = parse_overrides(sets, peak)
    project = load_project(ov)
    say = None if as_json else (lambda m: click.echo(m, err=True))
    warn_doc_versions(project.root / "docs" / "BENCHMARKS.md")
    if sweep_n is not None:
        _bench_sweep(project, sweep_n, jobs, threads, seconds, ov, repeat, controller, experiments, as_json, say,
                     lockstep)
        return
    res = bench(project, list(experiments) or None, controller=controller, seconds=seconds, overrides=ov,
                repeat=repeat, progress=say)
    if as_json:
        emit_json(res)
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    m = res["machine"]
    con.print(f"machine: {m['nproc']} CPUs, {m['cpu']}; Python {m['python']}, numpy {m['numpy']}, "
              f"MuJoCo {m['mujoco']}")
    t = Table(title=f"simulated s per wall s (best of {repeat})")
    for col in ("experiment", "sim s", "with log", "no log", "raw mj_step", "vs raw", "no log vs raw", "MB"):
        t.add_column(col, justify="right")
    for r in res["experiments"]:
        t.add_row(f"{r['experiment']} ({r['controller']})", f"{r['sim_seconds']:g}",
                  f"{r['stack_logging']['sim_s_per_wall_s']:.2f}", f"{r['stack_no_logging']['sim_s_per_wall_s']:.2f}",
                  f"{r['raw_mj_step']['sim_s_per_wall_s']:.2f}", f"{r['stack_vs_raw']:.3f}",
                  f"{r['ratios']['no_logging_vs_raw']:.3f}", f"{r['memory']['maxrss_MB']:.0f}")
    con.print(t)
    from .runner.bench import SLOTS

    t = Table(title="microseconds per 1 kHz tick, median (mean) of the instrumented run")
    t.add_column("part")
    for r in res["experiments"]:
        t.add_column(r["experiment"], justify="right")
    for s in SLOTS:
        t.add_row(s, *[f"{r['per_tick']['median_us'][s]:.1f} ({r['per_tick']['mean_us'][s]:.1f})"
                       for r in res["experiments"]])
    con.print(t)
    con.print("MB: peak resident set size of the process; per tick: inner_loop = the 5 firmware ticks, "
              "physics = the 5 MuJoCo steps", style="dim")
    con.print(f"stack_vs_raw (impact): {res['stack_vs_raw']}  target {res['target_stack_vs_raw']}", style="bold")


def _bench_sweep(project, n, jobs, threads, seconds, ov, repeat, controller, experiments, as_json, say, lockstep):
    """``scitdog bench --sweep N``: the batched engine's aggregate throughput."""
    from .runner.bench import bench_sweep, machine_info

    exp = experiments[0] if experiments else "impact"
    res = bench_sweep(project, n, jobs=jobs, threads=threads, seconds=seconds, overrides=ov, repeat=repeat,
                      base=controller or "linear-hs-ld", experiment=exp, lockstep=lockstep, progress=say)
    out = {"machine": machine_info(), "sweep_vs_raw_core": res["sweep_vs_raw_core"],
           "target_sweep_vs_raw_core": res["target_sweep_vs_raw_core"], "sweep": res}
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
    click.echo(f"sweep_vs_raw_core: {out['sweep_vs_raw_core']}  target {out['target_sweep_vs_raw_core']}")


@main.command("sweep")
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
    from .runner.sweep import DEFAULT_X, DEFAULT_Y, pareto_plot, parse_grid, run_sweep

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
    from rich.console import Console
    from rich.table import Table

    con = Console()
    names = list(res["grid"])
    t = Table(title=f"{experiment}: sweep of {res['base']} ({len(res['points'])} points"
                    f"{', ci durations' if ci else ''}); * = Pareto front")
    t.add_column("run")
    for n in names:
        t.add_column(n, justify="right")
    show = [k for k in keys if any(k in p.metrics for p in res["points"] + res["named"])] or \
        sorted({k for p in res["points"] for k in p.metrics})[:5]
    for k in show:
        t.add_column(k, justify="right")
    t.add_column("")

    def fmt(v):
        return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    for i, p in enumerate(res["points"]):
        t.add_row(str(i + 1), *[f"{p.params[n]:g}" for n in names], *[fmt(p.metrics.get(k)) for k in show],
                  "FAILED" if p.error else ("*" if p.pareto else ""))
    for p in res["named"]:
        t.add_row(f"[bold]{p.label}[/]", *[""] * len(names), *[fmt(p.metrics.get(k)) for k in show],
                  ("= grid" if p.reused_from else "") + (" FAILED" if p.error else ""))
    con.print(t)
    a = res["aggregate"]
    con.print(f"{a['runs']} runs, {a['physics_steps']} physics steps in {a['wall_s']:.1f} s on {res['workers']} "
              f"workers (batches of up to {res['batch']} robots): {a['physics_steps_per_s']:.0f} physics steps/s "
              "aggregate "
              f"({a['sim_s_per_wall_s']:.2f} simulated s per wall s)")
    if plot:
        con.print(f"Pareto plot: {plot}")
    if res["log_dir"]:
        con.print(f"logs: {res['log_dir']}")
