"""The ``scitdog`` command line.

Every command that reports results accepts ``--json`` and then prints exactly one JSON object on
stdout (human output, progress and warnings go to stderr). User errors are one line on stderr
with a non-zero exit code (2 for bad configuration), never a traceback.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import click

from . import __version__
from .errors import ConfigError, ScitdogError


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
    click.echo(f"scitdog: error: {msg}", err=True)


class ScitdogGroup(click.Group):
    """Turns user errors into one line and an exit code; never a traceback."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ScitdogError as e:
            err(str(e))
            ctx.exit(e.exit_code)
        except KeyboardInterrupt:
            err("interrupted")
            ctx.exit(130)


def _project(overrides=()):
    from .config import Project

    return Project.load(overrides=overrides)


@click.group(cls=ScitdogGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="scitdog")
def main():
    """scitdog: run SCIT Dog compliant-leg experiments in MuJoCo or on CAN motors, log to MCAP.

    \b
    Typical use:
      scitdog run impact --peak 800      # jump-and-land experiment, nonlinear + 4 linear
      scitdog compare linear nonlinear   # paper's comparison, table + figures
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

    p = _project()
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
    from rich.console import Console
    from rich.table import Table

    t = Table(title="controllers (configs/controllers.yaml)")
    for col in ("name", "K_vs [N/m]", "K_d [N s/m]", "wire comp.", "description"):
        t.add_column(col)
    for r in rows:
        ks = "{:g}-{:g}".format(*r["k_vs_range_N_per_m"]) if r["stiffness"]["type"] != "constant" else f"{r['stiffness']['k']:g}"
        kd = "{:g}-{:g}".format(*r["k_d_range_Ns_per_m"]) if r["damping"]["type"] != "constant" else f"{r['damping']['k']:g}"
        ks = f"{r['stiffness']['type']} {ks}" if r["stiffness"]["type"] != "constant" else ks
        kd = f"{r['damping']['type']} {kd}" if r["damping"]["type"] != "constant" else kd
        t.add_row(r["name"], ks, kd, "yes" if r["wire_compensation"] else "no", r["description"])
    con = Console()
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
    p = _project()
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
    from rich.console import Console
    from rich.table import Table

    t = Table(title="experiments (experiments/*.yaml)")
    for col in ("name", "duration [s]", "default controllers", "description"):
        t.add_column(col)
    for r in rows:
        t.add_row(r["name"], f"{r['duration_s']:g}", ", ".join(r["controllers"]) or "-", r["description"])
    Console().print(t)


@main.command("check")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def check_cmd(files, as_json):
    """Validate config or experiment files (robot, controllers, can, experiment) before running."""
    from .config.schema import check_file

    results = []
    for f in files:
        kind = check_file(f)
        results.append({"file": f, "kind": kind, "ok": True})
        if not as_json:
            click.echo(f"{f}: ok ({kind})")
    if as_json:
        emit_json({"ok": True, "files": results})


def run_main():  # pragma: no cover - entry point alias
    main()
