"""``scitdog bench``: how fast the whole stack runs, against bare MuJoCo on the same model.

For each experiment, in one process on one machine:

* ``stack_logging``: :func:`~scitdog_cli.runner.run.run_experiment` as ``scitdog run`` does it
  (firmware model every physics step, 1 kHz controller, every signal to MCAP), simulated
  seconds per wall second of the run loop (``RunResult.wall_s``: log opened, run, finished;
  the metrics read-back afterwards is not included);
* ``stack_no_logging``: the same with ``log_enabled=False``;
* ``raw_mj_step``: bare ``mj_step`` (one C call, ``nstep`` = the run's physics steps) on the
  same MuJoCo model from the stand pose
  (:func:`~scitdog_cli.backends.sim.backend.raw_mj_step_rate`);
* their ratios, ``stack_vs_raw`` = stack with logging / raw (1.0 would be free control and
  logging);
* the per-tick cost of each part, from one extra instrumented run (:class:`TickProfiler`:
  ``perf_counter_ns`` around each part into a preallocated array; off, the hook costs one
  attribute read per tick);
* peak memory: Python/numpy allocations traced during the warm-up run (``tracemalloc``) and
  the process's peak resident set size.

The machine is shared and noisy: every throughput figure is the best of ``repeat`` runs.
Physics is single-threaded for a run (results must not depend on the CPU count).
"""
from __future__ import annotations

import contextlib
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

#: Slots of :attr:`TickProfiler.ns` (the first three are written by the sim backend).
SLOTS = ("inner_loop", "physics", "backend_other", "outer_loop", "glue", "logging", "total")
_INNER, _PHYS, _BACK, _OUTER, _GLUE, _LOG, _TOTAL = range(len(SLOTS))


class TickProfiler:
    """Per-tick nanoseconds of each part of the loop, into one preallocated int64 array.

    The sim backend (built while :func:`profiling` is active) writes the firmware model
    (``inner_loop``: all ``n_sub`` firmware ticks of the outer period), the physics steps and
    its own bookkeeping (sensors, divergence check); the runner's tick loop writes the outer
    loop (``hooks.before`` + ``controller.step``), the glue between them and the logging
    (truth, MCAP rows, transforms) through :meth:`record_tick`.
    """

    def __init__(self, max_ticks: int):
        self.ns = np.zeros((int(max_ticks), len(SLOTS)), dtype=np.int64)
        self.tick = 0
        self.n = 0

    def record_tick(self, k: int, p0: int, p1: int, p2: int, p3: int, p4: int) -> None:
        """Timestamps: tick start, after the controller, after ``apply_action``, after the
        observation and ``hooks.after``, after logging."""
        row = self.ns[k]
        row[_OUTER] = p1 - p0
        # glue: apply_action outside the backend's own timers (clamp, call), record_applied,
        # get_latest_observation, hooks.after
        row[_GLUE] = (p2 - p1) - (row[_INNER] + row[_PHYS] + row[_BACK]) + (p3 - p2)
        row[_LOG] = p4 - p3
        row[_TOTAL] = p4 - p0
        self.n = k + 1

    def summary(self, n_sub: int) -> dict:
        """Mean and median microseconds per tick of each part (and physics per step)."""
        a = self.ns[: self.n] / 1e3
        if a.shape[0] == 0:
            return {}
        out = {"ticks": int(a.shape[0])}
        out["mean_us"] = {s: round(float(a[:, i].mean()), 2) for i, s in enumerate(SLOTS)}
        out["median_us"] = {s: round(float(np.median(a[:, i])), 2) for i, s in enumerate(SLOTS)}
        out["physics_us_per_step"] = round(float(a[:, _PHYS].mean()) / n_sub, 2)
        out["inner_loop_us_per_step"] = round(float(a[:, _INNER].mean()) / n_sub, 2)
        return out


@contextlib.contextmanager
def profiling(max_ticks: int):
    """A :class:`TickProfiler` to hand to ``run_experiment(profiler=...)`` (no global state)."""
    yield TickProfiler(max_ticks)


def machine_info() -> dict:
    """CPU count and model, Python, numpy, MuJoCo, mcap versions (for BENCHMARKS.md)."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or "unknown"
    import mujoco

    from .recorder import package_versions

    v = package_versions()
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version(), "numpy": v.get("numpy"),
            "mujoco": mujoco.__version__, "mcap": v.get("mcap"), "platform": platform.platform()}


def _maxrss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(r / 1024.0 if sys.platform != "darwin" else r / 1e6, 1)


def bench_experiment(project, exp_name: str, controller: str | None = None, *, seconds: float | None = None,
                     overrides=(), repeat: int = 3, out_dir: Path | None = None, progress=None) -> dict:
    """Benchmark one experiment (see module docstring); returns a plain dict."""
    from .. import _fused
    from ..backends.sim.backend import SimBackend, raw_mj_step_rate
    from ..backends.sim.mjcf import stand_qpos
    from .assembly import build_setup
    from .run import run_experiment

    ov = list(overrides)
    if seconds is not None:
        ov.append(("duration_s", float(seconds)))
    from .plan import plan

    exp, _ = project.experiment(exp_name, ov)
    first = plan(project, exp_name, [controller] if controller else [], ov)[0]   # the planner's first run
    controller, wire_comp = first.controller, first.wire_comp
    tmp = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="scitdog-bench-"))
    say = progress or (lambda msg: None)

    def run(log: bool, profiler=None):
        return run_experiment(project, exp_name, controller, overrides=ov, out_dir=tmp, progress=False,
                              wire_comp=wire_comp, log_enabled=log, profiler=profiler)

    try:
        # warm-up (imports, caches) with allocation tracing: the peak Python/numpy memory
        say(f"{exp_name}: warm-up (tracemalloc)")
        tracemalloc.start()
        r0 = run(True)
        _, peak_traced = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        duration = r0.duration_s
        setup = build_setup(exp, project.robot)
        b = SimBackend(project.robot, setup=setup, seed=exp.seed)
        n_ticks = int(round(duration / b.dt_outer_s))
        n_steps = n_ticks * b.n_sub * getattr(b, "n_phys", 1)     # physics steps (firmware ticks x steps per tick)
        best = {"log": np.inf, "nolog": np.inf, "raw": 0.0}
        for i in range(max(1, int(repeat))):
            say(f"{exp_name}: timing {i + 1}/{repeat}")
            best["log"] = min(best["log"], run(True).wall_s)
            best["nolog"] = min(best["nolog"], run(False).wall_s)
            best["raw"] = max(best["raw"], raw_mj_step_rate(b.model, n_steps, qpos=stand_qpos(b.model, project.robot,
                                                                                               setup)))
        say(f"{exp_name}: instrumented run")
        with profiling(n_ticks + 1) as prof:
            r_prof = run(True, prof)
        ticks = prof.summary(b.n_sub)
    finally:
        if out_dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    raw_wall = n_steps / best["raw"]

    def rate(wall):
        return {"wall_s": round(wall, 4), "sim_s_per_wall_s": round(duration / wall, 3),
                "physics_steps_per_s": round(n_steps / wall, 1)}

    out = {
        "experiment": exp_name, "type": exp.type, "controller": controller or "none",
        "sim_seconds": duration, "ticks": n_ticks, "physics_steps": n_steps, "n_sub": b.n_sub,
        "stack_logging": rate(best["log"]),
        "stack_no_logging": rate(best["nolog"]),
        "raw_mj_step": rate(raw_wall),
        "stack_vs_raw": round(raw_wall / best["log"], 4),
        "ratios": {"stack_vs_raw": round(raw_wall / best["log"], 4),
                   "no_logging_vs_raw": round(raw_wall / best["nolog"], 4),
                   "logging_vs_no_logging": round(best["nolog"] / best["log"], 4)},
        "per_tick": ticks,
        "instrumented_wall_s": round(r_prof.wall_s, 4),
        "memory": {"peak_traced_MB": round(peak_traced / 2 ** 20, 2), "maxrss_MB": _maxrss_mb()},
        "repeat": int(repeat),
        # the fused tick (scitdog_cli._fused) ran: numba available and SCITDOG_NO_NUMBA unset
        "fused_tick": _fused.AVAILABLE,
    }
    return out


def bench(project, experiments=None, *, controller: str | None = None, seconds: float | None = None,
          overrides=(), repeat: int = 3, progress=None) -> dict:
    """:func:`bench_experiment` for each experiment (default: every sim experiment)."""
    names = list(experiments) if experiments else [
        n for n in project.experiment_files() if project.experiment(n)[0].backend == "sim"]
    t0 = time.perf_counter()
    rows = [bench_experiment(project, n, controller, seconds=seconds, overrides=overrides, repeat=repeat,
                             progress=progress) for n in names]
    by = {r["experiment"]: r["stack_vs_raw"] for r in rows}
    head = by.get("impact", rows[0]["stack_vs_raw"] if rows else None)
    return {"machine": machine_info(), "stack_vs_raw": head, "stack_vs_raw_by_experiment": by,
            "target_stack_vs_raw": 0.55, "experiments": rows, "bench_wall_s": round(time.perf_counter() - t0, 2)}
