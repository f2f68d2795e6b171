"""The ``scitdog`` command line.

Every command that reports results accepts ``--json`` and then prints exactly one JSON object on
stdout (human output, progress and warnings go to stderr). User errors are one line on stderr
with a non-zero exit code (2 for bad configuration), never a traceback.
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import click

from . import __version__
from .errors import ScitdogError


def _jsonable(x: Any) -> Any:
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def emit_json(obj: dict) -> None:
    click.echo(json.dumps(_jsonable(obj), indent=2, sort_keys=False))


def err(msg: str) -> None:
    try:
        click.echo(f"scitdog: error: {msg}", err=True)
    except OSError:             # the terminal is gone (a hangup): the log says it all
        pass


def warn(msg: str) -> None:
    click.echo(f"scitdog: warning: {msg}", err=True)


def warn_doc_versions(doc: Path) -> None:
    """One warning line when ``doc`` (RESULTS.md, BENCHMARKS.md) records other result versions."""
    from .runner.versions import doc_version_warning

    w = doc_version_warning(doc)
    if w:
        warn(w)


class ScitdogGroup(click.Group):
    """Turns user errors into one line and an exit code; never a traceback."""

    def resolve_command(self, ctx, args):
        name = args[0] if args else None
        if name and not name.startswith("-") and self.get_command(ctx, name) is None:
            from .errors import did_you_mean

            ctx.fail(f"No such command {name!r}{did_you_mean(name, self.list_commands(ctx))}.")
        return super().resolve_command(ctx, args)

    def invoke(self, ctx):
        try:
            with CompileNotice():
                return super().invoke(ctx)
        except ScitdogError as e:
            err(str(e))
            ctx.exit(e.exit_code)
        except KeyboardInterrupt:
            err("interrupted")
            ctx.exit(130)
        except (click.exceptions.Exit, click.ClickException, click.exceptions.Abort, SystemExit):
            raise
        except Exception as e:  # a bug, not a user error: one line, traceback on request
            import os

            if os.environ.get("SCITDOG_DEBUG"):
                raise
            err(f"internal error: {type(e).__name__}: {e} (set SCITDOG_DEBUG=1 for the traceback)")
            ctx.exit(1)


class CompileNotice:
    """Says once on stderr that numba is compiling the kernels (the first run on a machine
    only), shows how many are done on a terminal, and reports the measured wait at the end;
    silent when every kernel comes from the cache (:mod:`scitdog_cli.model.kernel_cache`)."""

    def __init__(self, stream=None) -> None:
        self.stream = stream
        self.n = 0
        self.t0: float | None = None
        self.t_last = 0.0
        self.watch = None

    def _echo(self, msg: str, nl: bool = True) -> None:
        click.echo(msg, err=True, nl=nl, file=self.stream)

    def start(self, name: str) -> None:
        import time

        if self.t0 is None:
            from .runner.warmup import EXPECTED_WAIT_S

            self.t0 = time.perf_counter()
            self._echo(f"scitdog: compiling the numba kernels (first run on this machine only, ~{EXPECTED_WAIT_S} s; "
                       "cached for every later run; `scitdog warmup` does it ahead)")

    def end(self, name: str, dt: float) -> None:
        import time

        self.n += 1
        self.t_last = time.perf_counter()
        if sys.stderr.isatty() and self.stream is None:
            self._echo(f"\r  {self.n} kernels compiled ({name}, {dt:.1f} s)\x1b[K", nl=False)

    def __enter__(self):
        from .model.kernel_cache import watch_compiles

        self.watch = watch_compiles(self.start, self.end)
        self.watch.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        assert self.watch is not None
        self.watch.__exit__(*exc)
        if self.t0 is not None:
            if sys.stderr.isatty() and self.stream is None:
                self._echo("")
            self._echo(f"scitdog: {self.n} kernel compilations took {self.t_last - self.t0:.1f} s; later runs load "
                       "them from the cache")


def console(stderr: bool = False):
    """A rich console: ``$COLUMNS`` or the terminal wide; 200 columns into a pipe or a file."""
    from .analysis.tables import make_console

    return make_console(stderr)


def executor_options(f):
    """The options that say where a command's runs go (``compare``, ``sweep``): ``--executor``,
    ``--scheduler``, ``--batch``, ``--threads``."""
    opts = [
        click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True,
                     help="where the runs go: this machine's processes, or a dask.distributed cluster"),
        click.option("--scheduler", metavar="tcp://HOST:PORT", help="--executor dask: the scheduler's address"),
        click.option("--batch", type=click.IntRange(1, 1024), default=None, metavar="N",
                     help="robots per process in the batched engine (default 32; 1 = one process per run)"),
        click.option("--threads", type=click.IntRange(1, 64), default=1, show_default=True,
                     help="threads per batch (MuJoCo's steps run outside the GIL)"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def load_project(overrides=()):
    from .config import Project

    return Project.load(overrides=overrides)


def _project_option(ctx, param, value):
    if value:   # every command (and compare's worker processes) resolves the project from here
        from .config import PROJECT_ENV

        os.environ[PROJECT_ENV] = str(Path(value).resolve())   # checked when the project is loaded
    return value


def _robot_overlay_option(ctx, param, value):
    if value:   # like --project: an environment variable, so compare's worker processes see it too
        from .config import ROBOT_OVERLAY_ENV, apply_robot_overlay, project_root
        from .config.schema import read_yaml
        from .errors import ConfigError, ScitdogError

        p = Path(value).resolve()
        try:
            if not p.is_file():
                raise ConfigError(str(value), "<file>", "expected an existing robot overlay YAML file (not found)")
            apply_robot_overlay(read_yaml(project_root() / "configs" / "robot.yaml"), p)   # checked now: exit 2
            os.environ[ROBOT_OVERLAY_ENV] = str(p)
            load_project()                                      # its values through the robot schema
        except ScitdogError as e:
            os.environ.pop(ROBOT_OVERLAY_ENV, None)
            err(str(e))
            ctx.exit(2)
    return value


def _complete_experiments(ctx, param, incomplete):
    """Shell completion: experiment names of the current project (and `all`)."""
    try:
        from .config import project_root

        names = [p.stem for p in sorted((project_root() / "experiments").glob("*.yaml"))] + ["all"]
    except Exception:
        return []
    return [n for n in names if n.startswith(incomplete)]


def _complete_controllers(ctx, param, incomplete):
    """Shell completion: controller and group names from configs/controllers.yaml."""
    try:
        from .config import project_root
        from .config.schema import read_yaml

        raw = read_yaml(project_root() / "configs" / "controllers.yaml")
        names = list(raw.get("controllers", {})) + list(raw.get("groups", {}))
    except Exception:
        return []
    return [n for n in names if n.startswith(incomplete)]


@click.group(cls=ScitdogGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="scitdog")
@click.option("--project", type=click.Path(file_okay=False), expose_value=False, is_eager=True,
              callback=_project_option, metavar="DIR",
              help="project directory with configs/ and experiments/ (default: $SCITDOG_PROJECT, the current "
                   "directory if it has configs/, else the packaged defaults)")
@click.option("--robot-overlay", type=click.Path(dir_okay=False), expose_value=False, callback=_robot_overlay_option,
              metavar="FILE", help="apply this robot.yaml overlay (scitdog identify --write) on top of configs/robot.yaml "
                                   "for every run, comparison, report and result")
def main():
    """scitdog: run SCIT Dog compliant-leg experiments in MuJoCo or on CAN motors, log to MCAP.

    \b
    Typical use:
      scitdog run impact --peak 800      # jump-and-land experiment, nonlinear + 4 linear
      scitdog compare linear nonlinear   # paper's comparison, table + figures
      scitdog compare linear nonlinear --seeds 10   # ... as a study: intervals, paired verdicts
      scitdog results                    # regenerate docs/RESULTS.md (every study)
      scitdog replay data/runs/<file>.mcap
      scitdog stability nonlinear        # paper eqs. (13)-(17) and discrete-time checks
    """


# ------------------------------------------------------------------------------- listing
@main.command("controllers")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def controllers_cmd(as_json):
    """List the controllers and groups defined in configs/controllers.yaml."""
    from .config import to_plain
    from .control.gains import make_schedule

    p = load_project()
    rows = []
    for name, c in p.controllers.controllers.items():
        ks, kd = make_schedule(to_plain(c.stiffness)), make_schedule(to_plain(c.damping))
        rows.append({"name": name, "description": c.description,
                     "stiffness": to_plain(c.stiffness), "damping": to_plain(c.damping),
                     "k_vs_range_N_per_m": list(ks.bounds()), "k_d_range_Ns_per_m": list(kd.bounds()),
                     "wire_compensation": c.wire_compensation})
    groups = {g: {e: list(m) for e, m in per.items()} for g, per in p.controllers.groups.items()}
    if as_json:
        emit_json({"controllers": rows, "groups": groups})
        return
    from rich.markup import escape
    from rich.table import Table

    t = Table(title="controllers (configs/controllers.yaml)")
    for col in ("name", "K_vs [N/m]", "K_d [N s/m]", "wire comp.", "description"):
        t.add_column(escape(col))
    for r in rows:
        ks = "{:g}-{:g}".format(*r["k_vs_range_N_per_m"]) if r["stiffness"]["type"] != "constant" else f"{r['stiffness']['k']:g}"
        kd = "{:g}-{:g}".format(*r["k_d_range_Ns_per_m"]) if r["damping"]["type"] != "constant" else f"{r['damping']['k']:g}"
        ks = f"{r['stiffness']['type']} {ks}" if r["stiffness"]["type"] != "constant" else ks
        kd = f"{r['damping']['type']} {kd}" if r["damping"]["type"] != "constant" else kd
        t.add_row(r["name"], ks, kd, "yes" if r["wire_compensation"] else "no", r["description"])
    con = console()
    con.print(t)
    g = Table(title="groups (a group means different controllers per experiment)")
    g.add_column("group")
    g.add_column("experiment")
    g.add_column("controllers")
    for name, per in groups.items():
        for e, m in per.items():
            g.add_row(name, e, ", ".join(m))
    con.print(g)


@main.command("experiments")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def experiments_cmd(as_json):
    """List the experiments defined in experiments/*.yaml."""
    p = load_project()
    rows = []
    for name, path in p.experiment_files().items():
        e, _ = p.experiment(name)
        rows.append({"name": name, "type": e.type, "file": str(path), "description": e.description,
                     "backend": e.backend, "duration_s": e.duration_s,
                     "controllers": p.resolve_controllers(list(e.controllers), e.type),
                     "criteria": list(e.criteria)})
    if as_json:
        emit_json({"experiments": rows})
        return
    from rich.markup import escape
    from rich.table import Table

    t = Table(title="experiments (experiments/*.yaml)")
    for col in ("name", "duration [s]", "default controllers", "description"):
        t.add_column(escape(col))
    for r in rows:
        t.add_row(r["name"], f"{r['duration_s']:g}", ", ".join(r["controllers"]) or "-", r["description"])
    console().print(t)


@main.command("check")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def check_cmd(files, as_json):
    """Validate config or experiment files (robot, controllers, can, experiment) before running."""
    from .config.schema import check_file

    results = []
    for f in files:
        kind = check_file(f)
        if kind == "can":       # the motor protocols' own rules (ranges, reply ids, bus budget)
            from .backends.can.config import load_can_config

            load_can_config(f)
        results.append({"file": f, "kind": kind, "ok": True})
        if not as_json:
            click.echo(f"{f}: ok ({kind})")
    if as_json:
        emit_json({"ok": True, "files": results})


def run_main():  # pragma: no cover - entry point alias
    main()


# ------------------------------------------------------------------------------------ run
def parse_overrides(sets, peak=None):
    from .config import parse_override

    ov = [parse_override(s) for s in sets]
    if peak is not None:
        ov.append(("inputs.peak_N", float(peak)))
    return ov


def plan_runs(project, exp_names, controllers, overrides):
    """(experiment, controller, wire_comp variant) triples for the requested runs (the one planner)."""
    from .runner.plan import plan_runs as _plan

    return _plan(project, exp_names, controllers, overrides)


def key_metrics(etype: str) -> list[str]:
    """The metrics the run tables show for an experiment type."""
    from .registry import experiment_type

    try:
        return list(experiment_type(etype).key_metrics)
    except KeyError:
        return []


def print_results_table(results, title="results", *, wide: bool = False, columns: str | None = None) -> None:
    """One titled table per experiment (``run all``: one section each): metrics (with units) as
    rows, one column per run (controller, variant, condition), the verdict last; fitted to the
    terminal (``wide``: one table however wide; ``columns``: the metrics to show). Under it,
    each failed criterion, what did not happen, and the log's warnings."""
    rows = [{"experiment": r.experiment, "type": r.experiment_type, "controller": r.controller, "variant": r.variant,
             "params": r.params, "metrics": r.metrics, "verdict": r.verdict, "passed": r.passed} for r in results]
    print_run_tables(rows, title, wide=wide, columns=columns)
    click.echo("logs:", err=True)
    for r in results:
        click.echo(f"  {r.log}  ({r.duration_s:g} s sim in {r.wall_s:.1f} s wall)", err=True)


def print_run_tables(rows: list[dict], title: str = "results", *, wide: bool = False, columns: str | None = None,
                     con=None) -> None:
    """:func:`print_results_table` of plain rows (``experiment``, ``type``, ``controller``,
    ``variant``, ``params``, ``metrics``, ``verdict``, ``passed``; optional ``label``)."""
    from rich.markup import escape

    from .analysis.tables import NOT_DEFINED_NOTE, fmt_value, metric_header, pick_columns, print_fitted, run_label
    from .runner.verdict import CAVEAT_NOTE, status_cell, verdict_lines

    con = con or console()
    by_exp: dict[str, list] = {}
    for r in rows:
        by_exp.setdefault(r["experiment"], []).append(r)
    for exp_name, rs in by_exp.items():
        etype = rs[0]["type"]
        available = sorted({k for r in rs for k in r["metrics"]})
        keys = pick_columns(columns, [k for k in key_metrics(etype) if k in available] or available[:6], available)
        cols, undefined, voided, caveat = [], False, False, False
        for r in rs:
            v = r.get("verdict") or {}
            void = set(v.get("void", ()))
            cells = []
            for k in keys:
                if k in void:
                    cells.append("[yellow]n/a[/]")
                    voided = True
                    continue
                c = fmt_value(r["metrics"].get(k))
                undefined |= c == "-"
                cells.append(c)
            cells.append(status_cell(v, r.get("passed")))
            caveat |= bool(v.get("caveats")) and v.get("status") == "pass"
            cols.append((r.get("label") or run_label(r["controller"], r["variant"], r["params"], sep="\n"), cells))
        notes = [NOT_DEFINED_NOTE] if undefined else []
        if voided:
            notes.append("n/a: not measured, the experiment did not happen in that run (below)")
        if caveat:
            notes.append(CAVEAT_NOTE)
        head = exp_name + (f" ({etype})" if etype != exp_name else "") + f": {title}"
        print_fitted(con, head, "metric", [metric_header(k) for k in keys] + ["verdict"], cols, wide=wide,
                     notes=tuple(notes))
        for r in rs:
            label = (r.get("label") or run_label(r["controller"], r["variant"], r["params"])).replace("\n", " ")
            for style, line in verdict_lines(label, r.get("verdict") or {}):
                con.print(f"  {escape(line)}", style=style, highlight=False)


@main.command("run")
@click.argument("experiment", shell_complete=_complete_experiments)
@click.option("--controller", "-c", "controllers", multiple=True, shell_complete=_complete_controllers,
              help="controller or group name (repeatable, comma-separated); default: the experiment's list")
@click.option("--peak", type=float, help="impact: peak force of the push in N (sets inputs.peak_N)")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="override a value: inputs.freq_hz=2, duration_s=1, robot.wire.K_w=2000, controller.damping.k=80")
@click.option("--out", "out_dir", type=click.Path(file_okay=False),
              help="directory for the MCAP logs (default data/runs in the current directory, or $SCITDOG_DATA/runs)")
@click.option("--seed", type=int, help="random seed (sensor noise); default from the experiment file")
@click.option("--ci", is_flag=True, help="use the experiment's shortened ci_duration_s")
@click.option("--strict", is_flag=True,
              help="exit with code 1 unless every run passes: a criterion failed, the experiment did not happen "
                   "(no push, ended early, ...) or a logged warning changes the result")
@click.option("--no-progress", is_flag=True, help="no progress bar")
@click.option("--wide", is_flag=True, help="one table however wide (default: fitted to the terminal)")
@click.option("--columns", metavar="M1,M2,...", help="the metrics the table shows (default: the experiment type's; "
                                                     "'all': every metric)")
@click.option("--backend", type=click.Choice(["sim", "can"]), default=None,
              help="sim (MuJoCo, default) or can (motors over python-can; see configs/can.yaml)")
@click.option("--can-config", type=click.Path(dir_okay=False), help="CAN map (default configs/can.yaml)")
@click.option("--can-interface", help="CAN: every bus's python-can interface (e.g. virtual); channels stay as configured")
@click.option("--can-channel", "can_channels", multiple=True, metavar="BUS=CHANNEL",
              help="CAN: move one bus to another channel (repeatable), e.g. FL=can4")
@click.option("--protocol", "protocols", multiple=True, metavar="[BUS=]NAME",
              help="CAN: motor protocol of every bus or of one bus (mit, cubemars, damiao)")
@click.option("--model", "models", multiple=True, metavar="[BUS=]NAME",
              help="CAN: motor model preset (can.yaml models:) of every bus or of one bus, e.g. FL=ak80-9")
@click.option("--simulate-motors", is_flag=True, help="CAN: answer with simulated MIT boards (no hardware)")
@click.option("--torque-limit", "torque_limit", type=float, metavar="NM",
              help="CAN bring-up mode: every joint's torque clamped to NM (controller, backend and packer)")
@click.option("--deadman", metavar="SPEC",
              help="CAN: the operator's hold-to-run stop: evdev:/dev/input/eventN[:BUTTON] (a gamepad) or "
                   "keyboard (bench: g arms, any key stops); required on real motors")
@click.option("--no-deadman", is_flag=True, help="CAN: run real motors without a deadman (logged as a warning)")
@click.option("--allow-no-watchdog", is_flag=True,
              help="CAN: enable motors whose firmware watchdog is off, unknown or too long (logged)")
@click.option("--imu", "imu_plugin", metavar="PLUGIN",
              help="CAN: the IMU plugin (udp, mip; its options from can.yaml imu.options), instead of can.yaml's")
@click.option("--realtime", is_flag=True,
              help="CAN: SCHED_FIFO, CPU pinning, mlockall, frozen GC for the run (each reported if it cannot be "
                   "applied); with --simulate-motors instead: the boards run in their own thread, paced at 1 kHz")
@click.option("--motor-plant", type=click.Choice(["mujoco", "paper"]), default="mujoco", show_default=True,
              help="simulated boards drive the MuJoCo robot or per-joint motor-wire-load models")
@click.option("--live", is_flag=True, help="serve the channels over the Foxglove WebSocket protocol while running")
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True,
              help="--live: TCP port on localhost (0 = any free port)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def run_cmd(experiment, controllers, peak, sets, out_dir, seed, ci, strict, no_progress, wide, columns, backend,
            can_config, can_interface, can_channels, protocols, models, simulate_motors, torque_limit, deadman,
            no_deadman, allow_no_watchdog, imu_plugin, realtime, motor_plant, live, port, as_json):
    """Run EXPERIMENT (a name from `scitdog experiments`, a YAML path, or `all`) in simulation.

    Writes one MCAP log per (controller, variant) under data/runs/ and prints the metrics.
    With --json the object holds the first run's `log`, `experiment`, `controller` and
    `metrics` at the top level and every run under `runs`.
    """
    from .runner.run import run_experiment

    ov = parse_overrides(sets, peak)
    project = load_project(ov)
    backend_opts = None
    can_flags = (can_interface or simulate_motors or can_channels or protocols or models or torque_limit is not None
                 or deadman or no_deadman or allow_no_watchdog or imu_plugin)
    if backend == "can" or can_flags:
        if backend == "sim":
            raise ScitdogError("--can-interface/--can-channel/--protocol/--model/--simulate-motors/--torque-limit/"
                               "--deadman/--imu need --backend can")
        if not simulate_motors and not deadman and not no_deadman:
            from .errors import ConfigError

            raise ConfigError("command line", "--deadman", "expected the operator's stop on real motors: --deadman "
                              "evdev:/dev/input/eventN (a gamepad, hold to run), --deadman keyboard (bench), or "
                              "--no-deadman (logged)")
        backend_opts = {"can_config": can_config, "interface": can_interface, "plant": motor_plant,
                        "simulate_motors": ("thread" if realtime else True) if simulate_motors else False,
                        "channels": list(can_channels), "protocols": list(protocols), "models": list(models),
                        # SCHED_FIFO etc. on real buses only: simulated boards share the interpreter with
                        # the loop and answer later under it (docs/BENCHMARKS.md, issue 11)
                        "realtime": realtime and not simulate_motors,
                        "allow_no_watchdog": allow_no_watchdog, "no_deadman": no_deadman}
        if torque_limit is not None:
            backend_opts["torque_limit_Nm"] = torque_limit
        if deadman:
            backend_opts["deadman"] = deadman
        if imu_plugin:
            backend_opts["imu"] = imu_plugin
    names = list(project.experiment_files()) if experiment == "all" else [experiment]
    plan = plan_runs(project, names, controllers, ov)
    results = []
    for exp_name, cname, wc in plan:
        if not as_json:
            click.echo(f"running {exp_name} / {cname or '-'}" + ("" if wc is None else f" / wire compensation {'on' if wc else 'off'}"), err=True)
        r = run_experiment(project, exp_name, cname, overrides=ov, out_dir=Path(out_dir) if out_dir else None,
                           seed=seed, ci=ci, progress=not no_progress and not as_json, wire_comp=wc,
                           backend_opts=backend_opts, live_port=port if live else None)
        results.append(r)
    if as_json:
        first = results[0].to_dict()
        emit_json({**first, "experiments": sorted({r.experiment for r in results}),
                   "runs": [r.to_dict() for r in results],
                   "passed": all(r.passed for r in results),
                   "strict_ok": all(r.strict_ok for r in results)})
    else:
        print_results_table(results, wide=wide, columns=columns)
    if strict and not all(r.strict_ok for r in results):
        sys.exit(1)


# ------------------------------------------------------------------------------ stability
@main.command("stability")
@click.argument("controller")
@click.option("--joint", type=click.Choice(["knee", "swing", "span", "all"]), default="all", show_default=True)
@click.option("--undamped-wire", is_flag=True, help="analyse with the paper's undamped wire (c_w = 0)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def stability_cmd(controller, joint, undamped_wire, as_json):
    """Stability of CONTROLLER's gain schedule: paper eqs. (13)-(17), Popov, eigenvalues, 1 kHz limit.

    Cartesian gains are mapped to joint space with the leg Jacobian at the nominal stance. The
    paper's criterion assumes load-side feedback; the robot feeds back motor-side encoders
    (collocated): both are reported, with the discrete-time limit of the 1 kHz loop. The JSON's
    top level is the knee (the wire-driven joint); `joints` holds every joint analysed.
    """
    from .config import to_plain
    from .control.gains import make_schedule
    from .control.stability import analyse_joint

    p = load_project()
    if controller not in p.controllers.controllers:
        from .errors import UnknownName, did_you_mean

        raise UnknownName(f"unknown controller {controller!r}{did_you_mean(controller, p.controllers.controllers)}; "
                          f"known: {', '.join(p.controllers.controllers)}")
    c = p.controllers.controllers[controller]
    ks, kd = make_schedule(to_plain(c.stiffness)), make_schedule(to_plain(c.damping))
    notes = []

    def rng(s, what):
        lo, hi = (float(x) for x in s.bounds())
        if not math.isfinite(hi):
            import numpy as np

            hi = float(s.evaluate(np.array([0.05]))[0])
            notes.append(f"{what} schedule is unbounded; examined up to its value at |e_r| = 5 cm ({hi:.4g})")
        return (lo, hi) if hi > lo else (lo,)

    kvs_cart, kd_cart = rng(ks, "stiffness"), rng(kd, "damping")
    joints = ["knee", "swing", "span"] if joint == "all" else [joint]
    reports = {}
    for j in joints:
        rep = analyse_joint(p.robot, j, kvs_cart=kvs_cart, kd_cart=kd_cart, wire_damping=not undamped_wire)
        reports[j] = rep.to_dict()
        reports[j]["messages"] = list(reports[j].get("messages", []))
    main_j = "knee" if "knee" in reports else joints[0]
    out = {"controller": controller, "joint": main_j, "kvs_cart_N_per_m": list(kvs_cart),
           "kd_cart_Ns_per_m": list(kd_cart), **reports[main_j],
           "stable": all(r["stable"] for r in reports.values()),
           "joints": reports, "notes": notes}
    if as_json:
        emit_json(stability_json(out))
        return
    _print_stability(out)


#: the unit each joint-space quantity of the stability report carries in the JSON's field names
STABILITY_UNITS = {"kd": "kd_Nms_per_rad", "kvs": "kvs_Nm_per_rad", "kvs_max": "kvs_max_Nm_per_rad",
                   "kvs_max_popov": "kvs_max_popov_Nm_per_rad", "kvs_max_hurwitz": "kvs_max_hurwitz_Nm_per_rad",
                   "kvs_max_motor_side": "kvs_max_motor_side_Nm_per_rad",
                   "kd_max_discrete": "kd_max_discrete_Nms_per_rad", "kd_limit_eq17": "kd_limit_eq17_Nms_per_rad",
                   "kd_rule_of_thumb": "kd_rule_of_thumb_Nms_per_rad", "c_w": "c_w_Nms_per_rad",
                   "J_m": "J_m_kgm2", "J_l": "J_l_kgm2", "B_m": "B_m_Nms_per_rad", "B_l": "B_l_Nms_per_rad",
                   "K_w": "K_w_Nm_per_rad"}


def stability_json(x):
    """The stability report with the unit in every joint-space field name (``kd_Nms_per_rad``)."""
    if isinstance(x, dict):
        return {STABILITY_UNITS.get(k, k): stability_json(v) for k, v in x.items()}
    if isinstance(x, list):
        return [stability_json(v) for v in x]
    return x


def _print_stability(out):
    from rich.markup import escape
    from rich.table import Table

    con = console()
    con.print(f"[bold]{out['controller']}[/]: K_vs {'-'.join(f'{x:g}' for x in out['kvs_cart_N_per_m'])} N/m, "
              f"K_d {'-'.join(f'{x:g}' for x in out['kd_cart_Ns_per_m'])} N s/m (Cartesian)")
    for j, r in out["joints"].items():
        pr = r["params"]
        t = Table(title=escape(f"{j}: J_m = {pr['J_m']:.3g} kg m^2, B_m = {pr['B_m']:.3g} Nm s/rad, J_l = "
                               f"{pr['J_l']:.3g} kg m^2, B_l = {pr['B_l']:.3g} Nm s/rad, K_w = "
                               + ("rigid" if pr["K_w"] is None else f"{pr['K_w']:g} Nm/rad")))
        t.add_column(escape("K_d [Nm s/rad]"), justify="right")
        for col in ("K_vs,max eq.(17) [Nm/rad]", "Popov K_vs,max [Nm/rad]", "Hurwitz K_vs,max [Nm/rad]",
                    "motor-side (eig) K_vs,max [Nm/rad]"):
            t.add_column(escape(col), justify="right")
        for i, kd in enumerate(r["kd"]):
            def g(key, r=r, i=i):
                v = r.get(key)
                v = v[i] if isinstance(v, list) else v
                return "inf" if v is None else f"{v:.4g}"
            t.add_row(f"{kd:.4g}", g("kvs_max"), g("kvs_max_popov"), g("kvs_max_hurwitz"), g("kvs_max_motor_side"))
        con.print(t)
        con.print(f"  examined K_vs (joint) {', '.join(f'{k:.4g}' for k in r.get('kvs', []))} Nm/rad; "
                  f"stable: {'[green]yes[/]' if r['stable'] else '[red]NO[/]'}"
                  f" (paper's load-side eq. 17: {'yes' if r.get('stable_load_side_eq17') else 'no'})")
        for m in r.get("messages", []):
            con.print(f"  - {m}")
    for n in out["notes"]:
        con.print(f"note: {n}")
    con.print(f"overall: {'[green]stable[/]' if out['stable'] else '[red]NOT stable[/]'} (robot's motor-side feedback, 1 kHz)")
# The subcommand modules register on `main` when imported, in this order (isort would merge them).
# isort: off
from . import cli_analysis  # noqa: E402,F401  (registers replay, compare, report)
from . import cli_hw  # noqa: E402,F401  (registers preflight)
from . import cli_speed  # noqa: E402,F401
from . import cli_export  # noqa: E402,F401  (registers export: --can, --merge, --csv, --parquet)
from . import cli_identify  # noqa: E402,F401  (registers identify)
from . import cli_project  # noqa: E402,F401  (registers init, completion)
from . import cli_ablation  # noqa: E402,F401  (registers ablation)
from . import cli_study  # noqa: E402,F401  (registers sensitivity, design, schema)
# isort: on
