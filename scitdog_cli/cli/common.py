"""What the ``scitdog`` commands share: JSON output, one-line errors and warnings, the compile
notice, the project and its overrides, the executor options, the planner's front and the
results tables. Commands import from here, never from the group (:mod:`scitdog_cli.cli.group`).

Every command that reports results accepts ``--json`` and then prints exactly one JSON object on
stdout (human output, progress and warnings go to stderr). User errors are one line on stderr
with a non-zero exit code (2 for bad configuration), never a traceback.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import click
import numpy as np

from ..analysis.tables import (
    NOT_DEFINED_NOTE,
    fmt_value,
    make_console,
    metric_header,
    pick_columns,
    print_fitted,
    run_label,
)
from ..config import PROJECT_ENV, ROBOT_OVERLAY_ENV, Project, apply_robot_overlay, parse_override, project_root
from ..config.schema import read_yaml
from ..engine.verdict import CAVEAT_NOTE, status_cell, verdict_lines
from ..engine.warmup import EXPECTED_WAIT_S
from ..errors import ConfigError, ScitdogError
from ..logs.versions import doc_version_warning
from ..model.kernel_cache import watch_compiles
from ..registry import experiment_type
from ..studies.plan import plan_runs as _plan


def _jsonable(x: Any) -> Any:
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
    w = doc_version_warning(doc)
    if w:
        warn(w)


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
        if self.t0 is None:
            self.t0 = time.perf_counter()
            self._echo(f"scitdog: compiling the numba kernels (first run on this machine only, ~{EXPECTED_WAIT_S} s; "
                       "cached for every later run; `scitdog warmup` does it ahead)")

    def end(self, name: str, dt: float) -> None:
        self.n += 1
        self.t_last = time.perf_counter()
        if sys.stderr.isatty() and self.stream is None:
            self._echo(f"\r  {self.n} kernels compiled ({name}, {dt:.1f} s)\x1b[K", nl=False)

    def __enter__(self):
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
    return make_console(stderr)


def can_link_options(*, prefix: str = "", protocol: bool = True,
                     simulate_help: str = "answer with simulated MIT boards (no hardware)"):
    """The options that say which CAN map, interface, channels, protocols and motor models a
    command uses, and whether simulated boards answer (``run``, ``preflight``, ``calibrate``):
    ``--can-config``, ``--can-interface``, ``--can-channel``, ``--protocol`` (unless
    ``protocol=False``), ``--model``, ``--simulate-motors``. ``prefix`` starts each help text
    but the first (``"CAN: "`` where the command also runs in simulation)."""
    opts = [
        click.option("--can-config", type=click.Path(dir_okay=False), help="CAN map (default configs/can.yaml)"),
        click.option("--can-interface",
                     help=f"{prefix}every bus's python-can interface (e.g. virtual); channels stay as configured"),
        click.option("--can-channel", "can_channels", multiple=True, metavar="BUS=CHANNEL",
                     help=f"{prefix}move one bus to another channel (repeatable), e.g. FL=can4"),
    ]
    if protocol:
        opts.append(click.option("--protocol", "protocols", multiple=True, metavar="[BUS=]NAME",
                                 help=f"{prefix}motor protocol of every bus or of one bus (mit, cubemars, damiao)"))
    opts += [
        click.option("--model", "models", multiple=True, metavar="[BUS=]NAME",
                     help=f"{prefix}motor model preset (can.yaml models:) of every bus or of one bus, e.g. FL=ak80-9"),
        click.option("--simulate-motors", is_flag=True, help=prefix + simulate_help),
    ]

    def deco(f):
        for o in reversed(opts):
            f = o(f)
        return f

    return deco


def executor_options(f):
    """The options that say where a command's runs go (``compare``, ``sweep``): ``--executor``,
    ``--scheduler``, ``--batch``, ``--threads``."""
    opts = [
        click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True,
                     help="where the runs go: this machine's processes, or a dask.distributed cluster"),
        click.option("--scheduler", metavar="tcp://HOST:PORT", help="--executor dask: the scheduler's address"),
        click.option("--batch", type=click.IntRange(1, 1024), default=None, metavar="N",
                     help="robots per process in the batched engine (default 32; 1 = one process per run)"),
        click.option("--threads", type=click.IntRange(1, 64), default=None,
                     help="threads per batch process (default: one process with a thread per core when every "
                          "run ticks in compiled segments, which release the GIL; else one process per core)"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def load_project(overrides=()):
    return Project.load(overrides=overrides)


def project_option(ctx, param, value):
    if value:   # every command (and compare's worker processes) resolves the project from here

        os.environ[PROJECT_ENV] = str(Path(value).resolve())   # checked when the project is loaded
    return value


def robot_overlay_option(ctx, param, value):
    if value:   # like --project: an environment variable, so compare's worker processes see it too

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


def complete_experiments(ctx, param, incomplete):
    """Shell completion: experiment names of the current project (and `all`)."""
    try:
        names = [p.stem for p in sorted((project_root() / "experiments").glob("*.yaml"))] + ["all"]
    except Exception:
        return []
    return [n for n in names if n.startswith(incomplete)]


def complete_controllers(ctx, param, incomplete):
    """Shell completion: controller and group names from configs/controllers.yaml."""
    try:
        raw = read_yaml(project_root() / "configs" / "controllers.yaml")
        names = list(raw.get("controllers", {})) + list(raw.get("groups", {}))
    except Exception:
        return []
    return [n for n in names if n.startswith(incomplete)]


def parse_overrides(sets, peak=None):
    ov = [parse_override(s) for s in sets]
    if peak is not None:
        ov.append(("inputs.peak_N", float(peak)))
    return ov


def plan_runs(project, exp_names, controllers, overrides):
    """(experiment, controller, wire_comp variant) triples for the requested runs (the one planner)."""
    return _plan(project, exp_names, controllers, overrides)


def key_metrics(etype: str) -> list[str]:
    """The metrics the run tables show for an experiment type."""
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


