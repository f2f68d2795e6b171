"""``scitdog sweep``: one experiment over a grid of controller parameters, on every core.

A base controller (default ``linear-hs-ld``) has its stiffness and/or damping replaced by
constants from the grid (``k_vs`` -> ``controller.stiffness = {type: constant, k: v}``,
``k_d`` -> ``controller.damping``); any other dotted key (``inputs.peak_N``,
``controller.span_damping``, ``robot.wire.K_w``) is passed on as an override. Every grid
point is one run (same seed), run by the one executor (:mod:`.executor`): by default the
batched engine (:mod:`.batch`: up to ``batch`` robots per process, metrics from memory unless
the logs are kept), ``batch=1`` one :func:`~scitdog_cli.engine.run.run_experiment` per
process; a local process pool or a Dask cluster; results depend neither on the number of
workers nor on the batching. The paper's named controllers for the experiment (group ``paper``) are run too,
or reused when one is exactly a grid point, and marked on a Pareto plot of knee load
against COM deviation (impact).
"""
from __future__ import annotations

import itertools
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..analysis.tables import metric_header
from ..config import to_plain
from ..control.leg_controller import ControllerSpec
from ..errors import ScitdogError, UnknownName, did_you_mean
from ..registry import experiment_type
from .executor import DEFAULT_BATCH, execute
from .plan import make_request

#: grid names that set a gain schedule to a constant
GAIN_KEYS = {"k_vs": "controller.stiffness", "k_d": "controller.damping"}
DEFAULT_X, DEFAULT_Y = "knee_load_avg_peak_Nm", "com_drop_from_ref_max_m"


def parse_grid(item: str) -> tuple[str, list[float]]:
    """``name=start:stop:num`` (inclusive, evenly spaced) or ``name=v1,v2,...``."""
    if "=" not in item:
        raise ScitdogError(f"--grid {item!r}: expected NAME=START:STOP:NUM or NAME=V1,V2,...")
    name, _, spec = item.partition("=")
    name = name.strip()
    if not name:
        raise ScitdogError(f"--grid {item!r}: empty name")
    try:
        if ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise ValueError
            a, b, n = float(parts[0]), float(parts[1]), int(parts[2])
            if n < 1:
                raise ValueError
            vals = [a] if n == 1 else [a + (b - a) * i / (n - 1) for i in range(n)]
        else:
            vals = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise ScitdogError(f"--grid {item!r}: expected NAME=START:STOP:NUM (NUM >= 1) or NAME=V1,V2,...") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ScitdogError(f"--grid {item!r}: no finite values")
    return name, [round(v, 12) for v in vals]


def grid_keys(project, exp_name: str, base: str) -> dict[str, list[str]]:
    """What ``--grid`` can sweep, by object: the base controller's gains (``k_vs``, ``k_d``) and
    every key of the experiment, the controller and the robot (as ``--set`` spells them)."""
    def numeric(d: Any, prefix: str = "") -> list[str]:        # the leaves a number can be swept into
        out: list[str] = []
        for k, v in (d.items() if isinstance(d, dict) else ()):
            if isinstance(v, dict):
                out += numeric(v, f"{prefix}{k}.")
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                out.append(f"{prefix}{k}")
        return out

    exp, _ = project.experiment(exp_name)
    return {"gains": list(GAIN_KEYS),
            "experiment": [k for k in numeric(to_plain(exp)) if k.split(".")[0] in ("inputs", "duration_s", "setup",
                                                                                   "trajectory")],
            "controller": numeric(to_plain(project.controller(base)), "controller."),
            "robot": numeric(to_plain(project.robot), "robot.")}


def check_grid_name(project, exp_name: str, base: str, name: str) -> None:
    """Refuse a grid name that sweeps nothing, naming what the swept objects hold (the base
    controller's gains first) and the closest names (difflib)."""
    keys = grid_keys(project, exp_name, base)
    every = [k for ks in keys.values() for k in ks]
    if name in every:
        return
    c = to_plain(project.controller(base))

    def sched(s: dict) -> str:
        return f"{s.get('type')} " + ", ".join(f"{k}={v:g}" for k, v in s.items() if isinstance(v, (int, float)))

    inputs = [k for k in keys["experiment"] if k.startswith("inputs.")]
    raise UnknownName(
        f"--grid {name}: nothing to sweep by that name{did_you_mean(name, every)}; the grid takes the base "
        f"controller {base}'s gains k_vs (its stiffness as a constant, N/m; now {sched(c['stiffness'])}) and k_d "
        f"(its damping as a constant, N s/m; now {sched(c['damping'])}), or any --set key: experiment {exp_name}'s "
        f"{', '.join(inputs) or 'inputs (none)'}, duration_s; controller.* ({', '.join(keys['controller'])}); "
        "robot.* (see configs/robot.yaml)")


def point_overrides(params: dict[str, float]) -> list[tuple[str, Any]]:
    ov: list[tuple[str, Any]] = []
    for name, v in params.items():
        if name in GAIN_KEYS:
            ov.append((GAIN_KEYS[name], {"type": "constant", "k": float(v)}))
        else:
            ov.append((name, float(v)))
    return ov


@dataclass
class SweepPoint:
    label: str
    controller: str
    params: dict[str, float]
    overrides: list = field(default_factory=list)
    named: bool = False            # a paper controller, not a grid point
    metrics: dict = field(default_factory=dict)
    wall_s: float = 0.0
    sim_s: float = 0.0
    physics_steps: int = 0
    log: str | None = None
    error: str | None = None
    reused_from: str | None = None
    pareto: bool = False

    def to_dict(self, keys=None) -> dict:
        m = self.metrics if keys is None else {k: self.metrics.get(k) for k in keys}
        d = {"label": self.label, "controller": self.controller, "params": self.params, "named": self.named,
             "metrics": m, "wall_s": round(self.wall_s, 3), "sim_s": self.sim_s,
             "physics_steps": self.physics_steps, "pareto": self.pareto}
        if self.log:
            d["log"] = self.log
        if self.error:
            d["error"] = self.error
        if self.reused_from:
            d["reused_from"] = self.reused_from
        return d


# --------------------------------------------------------------------------- driver
def pareto_front(points: list[SweepPoint], x: str, y: str) -> list[SweepPoint]:
    """Points not dominated in (x, y), both minimised (NaN/missing metrics never on the front)."""
    ok = [p for p in points if _finite(p.metrics.get(x)) and _finite(p.metrics.get(y))]
    front = []
    for p in ok:
        px, py = p.metrics[x], p.metrics[y]
        dominated = any((q.metrics[x] <= px and q.metrics[y] <= py) and (q.metrics[x] < px or q.metrics[y] < py)
                        for q in ok)
        if not dominated:
            front.append(p)
    return sorted(front, key=lambda p: p.metrics[x])


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _fmt(v: float) -> str:
    return f"{v:g}"


def plan_sweep(project, exp_name: str, grid: list[tuple[str, list[float]]], base: str,
               named: list[str] | None = None) -> tuple[list[SweepPoint], list[SweepPoint]]:
    """Grid points (cartesian product, in grid order) and the named controllers to mark."""
    exp, _ = project.experiment(exp_name)
    if not experiment_type(exp.type).needs_controller:
        raise ScitdogError(f"{exp_name}: the {exp.type} experiment has no controller gains to sweep")
    if base not in project.controllers.controllers:
        known = project.controllers.controllers
        raise UnknownName(f"unknown base controller {base!r}{did_you_mean(base, known)}; known: {', '.join(known)}")
    names = [n for n, _ in grid]
    if len(set(names)) != len(names):
        raise ScitdogError("--grid: a name appears twice")
    for n in names:
        check_grid_name(project, exp_name, base, n)
    points = []
    for combo in itertools.product(*[vals for _, vals in grid]):
        params = dict(zip(names, combo, strict=True))
        label = " ".join(f"{n}={_fmt(v)}" for n, v in params.items())
        ov = point_overrides(params)
        project.controller(base, ov)          # validate now (one-line error before any run)
        points.append(SweepPoint(label, base, params, ov))
    if named is None:
        grp = project.controllers.groups.get("paper", {})
        named = list(grp.get(exp.type, [])) if exp.type in grp else []
    extra = [SweepPoint(n, n, {}, [], named=True) for n in project.resolve_controllers(named, exp.type)] if named else []
    return points, extra


def _same_controller(project, a: SweepPoint, b: SweepPoint) -> bool:
    ca = ControllerSpec.from_config(project.controller(a.controller, a.overrides))
    cb = ControllerSpec.from_config(project.controller(b.controller, b.overrides))
    only_gains = all(k in GAIN_KEYS for k in a.params) and all(k in GAIN_KEYS for k in b.params)
    return ca == cb and only_gains


def run_sweep(project, exp_name: str, grid: list[tuple[str, list[float]]], *, base: str = "linear-hs-ld",
              overrides=(), ci: bool = False, jobs: int = 2, keep_logs: bool = False,
              out_dir: Path | None = None, named: list[str] | None = None, progress=None,
              executor: str = "local", scheduler: str | None = None, batch: int | None = None,
              threads: int | None = None) -> dict:
    """Run the sweep through the one executor; returns points, named controllers, Pareto front
    and throughput. ``batch``: robots per process of the batched engine (default
    :data:`.executor.DEFAULT_BATCH`; 1 = one process per run), ``threads`` per batch; without
    ``keep_logs`` the batched runs keep their signals in memory (no MCAP written)."""
    say = progress or (lambda msg: None)
    points, extra = plan_sweep(project, exp_name, grid, base, named)
    # a named controller identical to a grid point (e.g. linear-hs-ld at k_vs=1000, k_d=50) is reused
    todo = list(points)
    for e in extra:
        twin = next((p for p in points if _same_controller(project, p, e)), None)
        if twin is not None:
            e.reused_from = twin.label
        else:
            todo.append(e)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_root = Path(out_dir) if out_dir else project.data_dir / "sweeps"
    log_dir = out_root / f"{stamp}_{exp_name}_logs" if keep_logs else Path(tempfile.mkdtemp(prefix="scitdog-sweep-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    jobs = max(1, int(jobs))
    gov = [tuple(x) for x in overrides]
    t0 = time.perf_counter()
    try:
        reqs = [make_request(project, exp_name, p.controller, [*gov, *p.overrides], ci=ci) for p in todo]
        batch = DEFAULT_BATCH if batch is None else max(1, int(batch))
        outs = execute(project, reqs, log_dir, reuse=False, jobs=jobs, progress=False, quiet=True,
                       executor=executor, scheduler=scheduler, batch=batch, threads=threads, logs=keep_logs)
        for i, (p, o) in enumerate(zip(todo, outs, strict=True)):
            if o.error:
                p.error = o.error
            else:
                p.metrics, p.wall_s, p.sim_s = dict(o.metrics or {}), float(o.wall_s or 0.0), float(o.sim_s or 0.0)
                p.physics_steps, p.log = int(o.physics_steps or 0), (str(o.log) if keep_logs and o.log else None)
            say(_progress_line(i + 1, len(todo), p))
    finally:
        if not keep_logs:
            shutil.rmtree(log_dir, ignore_errors=True)
    wall = time.perf_counter() - t0
    for e in extra:
        if e.reused_from:
            twin = next(p for p in points if p.label == e.reused_from)
            e.metrics, e.wall_s, e.sim_s, e.physics_steps, e.log = twin.metrics, 0.0, twin.sim_s, 0, twin.log
    front = pareto_front(points, DEFAULT_X, DEFAULT_Y)
    for p in front:
        p.pareto = True
    ran = [p for p in todo if not p.error]
    steps = sum(p.physics_steps for p in ran)
    sim = sum(p.sim_s for p in ran)
    exp, _ = project.experiment(exp_name, list(overrides))
    return {
        "experiment": exp_name, "type": exp.type, "base": base, "ci": ci, "workers": jobs, "executor": executor,
        "batch": batch, "threads": threads,
        "grid": {n: v for n, v in grid}, "points": points, "named": extra, "pareto": front,
        "log_dir": str(log_dir) if keep_logs else None, "out_root": out_root,
        "aggregate": {"runs": len(ran), "failed": len(todo) - len(ran), "physics_steps": steps,
                      "sim_s": round(sim, 3), "wall_s": round(wall, 3),
                      "physics_steps_per_s": round(steps / wall, 1) if wall > 0 else None,
                      "sim_s_per_wall_s": round(sim / wall, 3) if wall > 0 else None,
                      "run_wall_s_sum": round(sum(p.wall_s for p in ran), 3)},
    }


def _progress_line(i: int, n: int, p: SweepPoint) -> str:
    if p.error:
        return f"[{i}/{n}] {p.label}: FAILED {p.error}"
    x, y = p.metrics.get(DEFAULT_X), p.metrics.get(DEFAULT_Y)
    mt = f"knee load {x:.3g} Nm, COM dev {y:.3g} m" if _finite(x) and _finite(y) else \
        ", ".join(f"{k} {v:.3g}" for k, v in list(p.metrics.items())[:2] if _finite(v))
    return f"[{i}/{n}] {p.label}: {mt} ({p.wall_s:.1f} s)"


def pareto_plot(result: dict, path: Path, x: str = DEFAULT_X, y: str = DEFAULT_Y) -> Path | None:
    """:func:`pareto_figure` as PNG at ``path``; None if the metrics are missing."""
    fig = pareto_figure(result, x, y)
    if fig is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def pareto_figure(result: dict, x: str = DEFAULT_X, y: str = DEFAULT_Y):
    """Every grid point (colour: first grid parameter, marker size: second), the Pareto front,
    and the named controllers labelled on the side towards the middle, inside the axes; the
    legend below the axes (never over a point). None if the metrics are missing."""
    pts = [p for p in result["points"] if _finite(p.metrics.get(x)) and _finite(p.metrics.get(y))]
    if not pts:
        return None
    from matplotlib.figure import Figure

    names = list(result["grid"])
    fig = Figure(figsize=(7.5, 6.0), dpi=120, layout="constrained")
    ax = fig.subplots()
    c = [p.params[names[0]] for p in pts]
    s: list[float] | float
    if len(names) > 1:
        v2 = [p.params[names[1]] for p in pts]
        lo, hi = min(v2), max(v2)
        s = [30 + 120 * ((v - lo) / (hi - lo) if hi > lo else 0.5) for v in v2]
    else:
        s = 50
    sc = ax.scatter([p.metrics[x] for p in pts], [p.metrics[y] for p in pts], c=c, s=s, cmap="viridis",
                    alpha=0.85, edgecolors="k", linewidths=0.4, label=f"grid ({result['base']} with constant gains)")
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label(names[0] + (" [N/m]" if names[0] == "k_vs" else " [N s/m]" if names[0] == "k_d" else ""))
    front = result["pareto"]
    if front:
        ax.plot([p.metrics[x] for p in front], [p.metrics[y] for p in front], "-", color="tab:red", lw=1.2,
                label="Pareto front")
    named = [p for p in result["named"] if _finite(p.metrics.get(x)) and _finite(p.metrics.get(y))]
    for p in named:
        ax.scatter([p.metrics[x]], [p.metrics[y]], marker="*", s=220, color="black" if "nonlinear" in p.label
                   else "tab:orange", edgecolors="k", zorder=5)
    # room for the labels inside the axes: a margin, then each label on the side towards the middle
    ax.margins(x=0.18, y=0.12)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for p in named:
        px, py = p.metrics[x], p.metrics[y]
        right, up = px < 0.5 * (x0 + x1), py < 0.5 * (y0 + y1)
        ax.annotate(p.label, (px, py), textcoords="offset points", xytext=(8 if right else -8, 8 if up else -8),
                    ha="left" if right else "right", va="bottom" if up else "top", fontsize=8)

    ax.set_xlabel(metric_header(x))
    ax.set_ylabel(metric_header(y))
    ax.set_title(f"{result['experiment']}: {len(result['points'])} grid points of {result['base']}, "
                 f"{len(named)} named controllers (lower left is better)", fontsize=10)
    ax.grid(alpha=0.3)
    # the legend below the axes: never over a point
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=2, fontsize=8, frameon=False,
               title=f"marker size: {names[1]}" if len(names) > 1 else None, title_fontsize=8)
    return fig
