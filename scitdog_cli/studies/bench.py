"""``scitdog bench``: how fast the whole stack runs, against bare MuJoCo on the same model.

For each experiment, in one process on one machine:

* ``stack_logging``: :func:`~scitdog_cli.engine.run.run_experiment` as ``scitdog run`` does it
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
import multiprocessing as mp
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from ..backends.sim.backend import SimBackend, raw_mj_step_rate
from ..backends.sim.mjcf import stand_qpos
from ..config.study import protocol_overrides, study_experiment
from ..engine.assembly import build_setup
from ..engine.run import run_experiment
from ..logs.reader import read_run
from ..logs.versions import package_versions
from ..logs.writer import LOG_COMPRESSION_ENV
from ..model.kernel_cache import AVAILABLE as fused_available
from .executor import LocalExecutor, batches, task_for
from .plan import make_request, plan
from .sensitivity import load
from .study_runs import RunStore, StudyRunner, cpu_now
from .sweep import point_overrides

#: Slots of :attr:`TickProfiler.ns` (the first three are written by the sim backend).
SLOTS = ("inner_loop", "physics", "backend_other", "outer_loop", "glue", "logging", "total")
_INNER, _PHYS, _BACK, _OUTER, _GLUE, _LOG, _TOTAL = range(len(SLOTS))


class TickProfiler:
    """Per-tick nanoseconds of each part of the loop, into one preallocated int64 array.

    The sim backend (built while :func:`profiling` is active) writes the firmware model
    (``inner_loop``: all ``n_sub`` firmware ticks of the outer period), the physics steps and
    its own bookkeeping (sensors, divergence check; with the compiled period the firmware ticks
    and the period's end are inside the one call, counted as physics, and ``inner_loop`` is 0); the runner's tick loop writes the outer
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
        out: dict[str, Any] = {"ticks": int(a.shape[0])}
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

    v = package_versions()
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version(), "numpy": v.get("numpy"),
            "scipy": v.get("scipy"), "numba": v.get("numba"), "mujoco": v.get("mujoco"), "mcap": v.get("mcap"),
            "platform": platform.platform()}


def _maxrss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(r / 1024.0 if sys.platform != "darwin" else r / 1e6, 1)


def bench_experiment(project, exp_name: str, controller: str | None = None, *, seconds: float | None = None,
                     overrides=(), repeat: int = 3, out_dir: Path | None = None, progress=None) -> dict:
    """Benchmark one experiment (see module docstring); returns a plain dict."""
    ov = list(overrides)
    if seconds is not None:
        ov.append(("duration_s", float(seconds)))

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
        # the fused ticks (control/outer_tick.py, backends/sim/tick.py) ran: numba there, SCITDOG_NO_NUMBA unset
        "fused_tick": fused_available,
        # the whole outer period as one compiled call (backends/sim/tick.period): the profile's
        # inner_loop is then 0, its firmware ticks counted in physics
        "compiled_period": b.compiled_period_active,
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
    head_row = next((r for r in rows if r["experiment"] == "impact"), rows[0] if rows else {})
    # issue 25's targets on mujoco 4.2: full logging >= 0.55, without logging >= 0.8
    return {"machine": machine_info(), "stack_vs_raw": head_row.get("stack_vs_raw"),
            "no_logging_vs_raw": head_row.get("ratios", {}).get("no_logging_vs_raw"), "stack_vs_raw_by_experiment": by,
            "target_stack_vs_raw": 0.55, "target_no_logging_vs_raw": 0.8, "experiments": rows,
            "bench_wall_s": round(time.perf_counter() - t0, 2)}


# --------------------------------------------------------------------------- sweep throughput
def _raw_worker(xml: str, qpos, n_steps: int, barrier, out) -> None:
    """One process of :func:`raw_parallel_rate`: compile, wait for the others, step."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(xml)
    barrier.wait()
    out.put(raw_mj_step_rate(m, n_steps, qpos=qpos))


def raw_parallel_rate(xml: str, n_procs: int, n_steps: int = 40000, qpos=None) -> float:
    """Aggregate physics steps per wall second of bare ``mj_step`` on ``n_procs`` processes at
    once (each its own model and data, started together): what the machine's cores give the
    physics alone, the ceiling of any sweep of independent robots (``sweep_vs_raw_core`` cannot
    exceed it divided by one core's rate)."""
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(n_procs), ctx.Queue()
    procs = [ctx.Process(target=_raw_worker, args=(xml, qpos, n_steps, barrier, out), daemon=True)
             for _ in range(n_procs)]
    for p in procs:
        p.start()
    try:
        rates = [out.get(timeout=300) for _ in procs]
    finally:
        for p in procs:
            p.join(timeout=10)
    return float(sum(rates))


def raw_rollout_rate(model, n_robots: int, nstep: int, calls: int, nthread: int, qpos=None) -> float:
    """Physics steps per wall second of ``mujoco.rollout`` (persistent pool of ``nthread``
    threads) stepping ``n_robots`` copies of ``model`` ``nstep`` steps per call, ``calls``
    times, each call continuing from the states the last returned (physics alone, zero
    controls): the ceiling of a batch whose physics goes through rollout."""
    import mujoco
    from mujoco import rollout

    d0 = mujoco.MjData(model)
    if qpos is not None:
        d0.qpos[:] = qpos
    mujoco.mj_forward(model, d0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d0, s0, spec)
    state = np.tile(s0, (int(n_robots), 1))
    ctrl = np.zeros((int(n_robots), int(nstep), model.nu))
    datas = [mujoco.MjData(model) for _ in range(int(nthread))]
    models = [model] * int(n_robots)
    with rollout.Rollout(nthread=int(nthread)) as r:
        r.rollout(models, datas, state, ctrl, nstep=int(nstep))            # warm-up (pool start)
        t0 = time.perf_counter()
        for _ in range(int(calls)):
            st, _ = r.rollout(models, datas, state, ctrl, nstep=int(nstep))
            state = st[:, -1, :]
        wall = time.perf_counter() - t0
    return int(n_robots) * int(nstep) * int(calls) / wall


def sweep_requests(project, n: int, *, base: str = "linear-hs-ld", overrides=(), experiment: str = "impact"):
    """An ``n``-point sweep of ``experiment``: ``base`` with constant stiffness ``k_vs`` evenly
    spaced over 500-1500 N/m (every point a different controller, same seed)."""
    vals = [1000.0] if n == 1 else [500.0 + 1000.0 * i / (n - 1) for i in range(n)]
    return [make_request(project, experiment, base, [*overrides, *point_overrides({"k_vs": round(v, 9)})])
            for v in vals]


def bench_sweep(project, n: int, *, jobs: int | None = None, threads: int | None = None, seconds: float | None = None,
                overrides=(), base: str = "linear-hs-ld", experiment: str = "impact", repeat: int = 3,
                rollout: bool = True, lockstep: bool = False, progress=None) -> dict:
    """``scitdog bench --sweep N``: the aggregate physics steps per wall second of an ``n``-point
    sweep (:func:`sweep_requests`) through the batched engine (one batch per worker process,
    ``jobs`` processes x ``threads`` threads, metrics from memory, no logs), against bare
    ``mj_step`` on one core on the same model (best of ``repeat`` before and ``repeat`` after
    the sweep): ``sweep_vs_raw_core``.
    The sweep's wall time is everything from the first task sent to the last result back
    (worker start, imports, model compile, runs, metrics). Memory: each batch's resident-set
    growth from after its first robot was built (imports and compiled kernels are paid once per
    process) to its sampled peak, divided by its robots (``lockstep``: every robot's signals
    grow at once, the worst case; one after the other a finished robot's signals are freed). ``rollout``: also
    the physics-alone ceiling of ``mujoco.rollout`` with ``n`` robots (5 steps = one firmware
    period of one outer tick per call, and 1 step per call as the firmware's coupling would
    need)."""
    say = progress or (lambda msg: None)
    n = max(1, int(n))
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    ov = list(overrides)
    if seconds is not None:
        ov.append(("duration_s", float(seconds)))
    reqs = sweep_requests(project, n, base=base, overrides=ov, experiment=experiment)
    tasks = [(i, task_for(project, r, log=False)) for i, r in enumerate(reqs)]
    exp, _ = project.experiment(experiment, ov)
    setup = build_setup(exp, project.robot)
    b = SimBackend(project.robot, setup=setup, seed=exp.seed)
    qpos = stand_qpos(b.model, project.robot, setup)

    def raw_core():
        """Best of ``repeat`` bare mj_step rates: per wall second and per CPU second."""
        best = (0.0, 0.0)
        for _ in range(max(1, int(repeat))):
            c0 = time.process_time()
            r = raw_mj_step_rate(b.model, 20000, qpos=qpos)
            best = (max(best[0], r), max(best[1], 20000 / max(time.process_time() - c0, 1e-9)))
        return best

    # bare mj_step before and after the sweep, the best of both: a moment of load on the shared
    # machine must not make the reference slow (and the ratio flattering)
    say("raw mj_step on one core, before the sweep")
    raw_before = raw_core()
    batch = -(-n // min(jobs, n))
    ex = LocalExecutor(jobs, batch=max(2, batch), threads=threads, lockstep=lockstep)
    procs, threads_used, why = ex.layout(tasks)
    procs = min(procs, len(batches(tasks, procs, ex.batch)))
    tmp = Path(tempfile.mkdtemp(prefix="scitdog-bench-sweep-"))
    say(f"sweep: {n} {experiment} runs, {procs} processes x {threads_used} threads ({why})")
    try:
        t0 = time.perf_counter()
        results = dict(ex.run(tasks, tmp))
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ok = [r for r in results.values() if r.get("ok")]
    steps = sum(int(round(r["sim_s"] / r["timestep_s"])) for r in ok)
    say("raw mj_step on one core, after the sweep")
    raw_after = raw_core()
    raw, raw_cpu = max(raw_before[0], raw_after[0]), max(raw_before[1], raw_after[1])
    agg = steps / wall if wall > 0 else 0.0
    cpu = sum(s["cpu_s"] for s in ex.stats)
    # the slowest process's ticking; batches of one process run one after the other: their sum
    ticks_of = [s["wall_s"] - s["build_s"] for s in ex.stats]
    tick_wall = sum(ticks_of) if procs <= 1 else max(ticks_of, default=0.0)
    # resident memory can be handed back (freed signals, allocator trimming): a tiny batch can
    # show no growth at all, never less than none
    per_robot = [max(0.0, s["rss_peak_MB"] - s["rss_after_first_MB"]) / s["robots"] for s in ex.stats if s["robots"]]
    out = {
        "experiment": experiment, "base": base, "points": n, "processes": procs, "threads": threads_used,
        "layout": why, "lockstep": bool(lockstep),
        "robots_per_batch": [s["robots"] for s in ex.stats], "failed": n - len(ok),
        "errors": sorted({r.get("error", "") for r in results.values() if not r.get("ok")})[:3],
        "sim_s": round(sum(r["sim_s"] for r in ok), 3), "physics_steps": steps, "wall_s": round(wall, 3),
        "engine_wall_s": round(max((s["wall_s"] for s in ex.stats), default=0.0), 3),
        "build_s": round(max((s["build_s"] for s in ex.stats), default=0.0), 3),
        "physics_steps_per_s": round(agg, 1),
        "raw_mj_step_core_steps_per_s": round(raw, 1),
        "sweep_vs_raw_core": round(agg / raw, 4) if raw > 0 else None,
        # the same without each process's start and its robots' builds: the engine's ticking
        # alone (the slowest batch from its first tick to its last metric), what a sweep
        # approaches as N grows; the difference to sweep_vs_raw_core is the fixed cost
        "ticking_s": round(tick_wall, 4),
        "ticking_vs_raw_core": round(steps / tick_wall / raw, 4) if raw > 0 and tick_wall > 0 else None,
        # the same per CPU second the workers got: what a core achieves when it is not shared
        # (this machine is; wall-clock figures then drop with the other processes' load)
        "worker_cpu_s": round(cpu, 3),
        "physics_steps_per_cpu_s": round(steps / cpu, 1) if cpu > 0 else None,
        "per_cpu_s_vs_raw_core": round(steps / cpu / raw_cpu, 4) if cpu > 0 and raw_cpu > 0 else None,
        "load_average": [round(x, 2) for x in os.getloadavg()],
        # issue 25's targets at N = 64 on a 2-core machine (the ceiling: raw_all_cores_vs_raw_core)
        "target_sweep_vs_raw_core": 1.5,
        "target_per_cpu_s_vs_raw_core": 0.85,
        "memory": {"per_robot_MB": round(max(per_robot), 2) if per_robot else None,
                   "batch_rss_peak_MB": [round(s["rss_peak_MB"], 1) for s in ex.stats],
                   "robots_in_2GB": int(2048 // max(per_robot)) if per_robot and max(per_robot) > 0 else None},
    }
    if jobs > 1:
        say(f"bare mj_step on {jobs} processes at once")
        par = raw_parallel_rate(b.mjcf_xml, jobs, qpos=qpos)
        out["raw_mj_step_all_cores_steps_per_s"] = round(par, 1)
        # the physics-alone ceiling of sweep_vs_raw_core on this machine now
        out["raw_all_cores_vs_raw_core"] = round(par / raw, 4) if raw > 0 else None
    if rollout:
        say("mujoco.rollout, physics alone")
        nth = jobs
        out["rollout_physics_only"] = {
            "robots": n, "nthread": nth,
            "steps_per_s_5_per_call": round(raw_rollout_rate(b.model, n, 5, max(20, 4000 // n), nth, qpos), 1),
            "steps_per_s_1_per_call": round(raw_rollout_rate(b.model, n, 1, max(100, 20000 // n), nth, qpos), 1)}
        r5 = out["rollout_physics_only"]
        r5["vs_raw_core_5_per_call"] = round(r5["steps_per_s_5_per_call"] / raw, 4)
        r5["vs_raw_core_1_per_call"] = round(r5["steps_per_s_1_per_call"] / raw, 4)
    return out


# ------------------------------------------------------------------------------ log sizes
#: ``scitdog bench --logs``: (compression setting, extra overrides) of each measured log
LOG_SETTINGS: tuple[tuple[str, tuple], ...] = (
    ("lz4", ()), ("zstd:1", ()), ("zstd:3", ()), ("none", ()), ("lz4", (("log.inner", False),)),
    ("zstd:1", (("log.inner", False),)),
)


def bench_logs(project, *, experiment: str = "impact", controller: str = "nonlinear", repeat: int = 3,
               settings=LOG_SETTINGS, progress=None) -> dict[str, Any]:
    """The size of one run's log and its write cost per tick under each chunk compression
    (``$SCITDOG_LOG_COMPRESSION``) and, for scale, without the 5 kHz ``/inner`` channel.

    Every setting runs ``repeat`` times, interleaved (the machine's load drifts); the write cost
    per tick is the mean of the log's own ``/timing logging_us`` (the recorder's rows, chunk
    compression and flushes included), best of the repeats; the file size is the run's MCAP
    (the same signals each time: seed and config fixed). Also the bytes per channel before
    compression (mcap's reader), which bound what any lossless chunk compression can do."""
    from mcap.reader import make_reader

    say = progress or (lambda m: None)
    bound = 0
    old = os.environ.get(LOG_COMPRESSION_ENV)
    acc: dict[int, dict[str, Any]] = {}
    try:
        with tempfile.TemporaryDirectory() as d:
            for rep in range(int(repeat)):
                for i, (comp, ov) in enumerate(settings):
                    os.environ[LOG_COMPRESSION_ENV] = comp
                    path = Path(d) / f"{i}_{rep}.mcap"
                    r = run_experiment(project, experiment, controller, overrides=list(ov), out_path=path,
                                       progress=False)
                    lg = read_run(path)["/timing"]["logging_us"].ravel()
                    a = acc.setdefault(i, {"compression": comp, "overrides": [list(x) for x in ov], "means": [],
                                           "medians": [], "walls": [], "ticks": int(lg.size)})
                    a["means"].append(float(lg.mean()))
                    a["medians"].append(float(np.median(lg)))
                    a["walls"].append(float(r.wall_s))
                    a["size_B"] = path.stat().st_size
                    if rep == 0:
                        raw: dict[str, int] = {}
                        streams: dict[str, list[bytes]] = {}
                        with open(path, "rb") as f:
                            for _, ch, msg in make_reader(f).iter_messages():
                                raw[ch.topic] = raw.get(ch.topic, 0) + len(msg.data)
                                streams.setdefault(ch.topic, []).append(msg.data)
                        a["message_bytes_by_topic"] = raw
                        if i == 0:         # how far any chunk compressor could go: zstd -19, whole streams
                            import zstandard

                            z = zstandard.ZstdCompressor(level=19)
                            bound = sum(len(z.compress(b"".join(v))) for v in streams.values())
                        del streams
                    say(f"  {comp}{' ' + str(dict(ov)) if ov else ''}: {a['size_B'] / 1e6:.2f} MB, logging "
                        f"{a['means'][-1]:.1f} us/tick (mean)")
    finally:
        if old is None:
            os.environ.pop(LOG_COMPRESSION_ENV, None)
        else:
            os.environ[LOG_COMPRESSION_ENV] = old
    rows = []
    for i in sorted(acc):
        a = acc[i]
        rows.append({"compression": a["compression"], "overrides": a["overrides"], "size_MB": a["size_B"] / 1e6,
                     "logging_us_per_tick_mean": min(a["means"]), "logging_us_per_tick_means": a["means"],
                     "logging_us_per_tick_median": min(a["medians"]), "run_wall_s": min(a["walls"]),
                     "ticks": a["ticks"], "message_MB_by_topic": {k: v / 1e6 for k, v in
                                                                  a.get("message_bytes_by_topic", {}).items()}})
    base = rows[0]
    for row in rows:
        row["size_vs_default"] = base["size_MB"] / row["size_MB"]
        row["cost_vs_default"] = row["logging_us_per_tick_mean"] / base["logging_us_per_tick_mean"]
    return {"experiment": experiment, "controller": controller, "repeat": int(repeat), "machine": machine_info(),
            "default": base["compression"], "settings": rows,
            "zstd19_whole_streams_MB": bound / 1e6,
            "zstd19_whole_streams_vs_default": base["size_MB"] / (bound / 1e6)}


#: ``scitdog bench --study``: issue 25's target for a 2,000-run study on this machine, minutes
STUDY_TARGET_MIN = 15.0
STUDY_PROJECTED_RUNS = 2000


def bench_study(project, n: int = 500, *, study: str = "impact_unknowns", jobs: int | None = None,
                threads: int | None = None, progress=None) -> dict:
    """``scitdog bench --study [N]``: ``n`` runs of a parameter study's protocol (``studies/STUDY.yaml``:
    a drop of each of its controllers in turn, every run with its own noise seed, so no two share
    a config hash) through the executor exactly as ``scitdog sensitivity`` runs them (batched
    engine, ``jobs`` processes x ``threads`` threads, metrics in memory, no MCAP, a throwaway run
    store). Reports runs per wall second and per CPU second of the process tree, and the wall
    time a ``STUDY_PROJECTED_RUNS``-run study would take at that rate, against
    ``STUDY_TARGET_MIN``."""
    say = progress or (lambda msg: None)
    n = max(1, int(n))
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    st, _ = load(project, study)
    ctrls = [st.controllers.nonlinear, *st.controllers.linear]
    fixed = list(protocol_overrides(st))
    with tempfile.TemporaryDirectory(prefix="scitdog-bench-study-") as d:
        runner = StudyRunner(project, study_experiment(st), RunStore(Path(d) / "runs.jsonl"), jobs=jobs,
                             threads=threads)
        reqs = [runner.request(ctrls[i % len(ctrls)], fixed, i // len(ctrls)) for i in range(n)]
        procs, n_threads, why = LocalExecutor(jobs, 2, threads).layout([(i, {"run": r.run}) for i, r in enumerate(reqs)])
        say(f"{n} runs of the {study} study's protocol ({len(ctrls)} controllers, one seed each), "
            f"{procs} processes x {n_threads} threads ({why}) ...")
        t0, c0 = time.perf_counter(), cpu_now()
        recs = runner.run_requests(reqs)
        wall, cpu = time.perf_counter() - t0, cpu_now() - c0
    failed = sum(1 for r in recs if r is None or r.get("error"))
    sim_s = sum(float(r.get("sim_s") or 0.0) for r in recs if r)
    rate = n / wall if wall > 0 else float("nan")
    projected_min = STUDY_PROJECTED_RUNS / rate / 60.0 if rate > 0 else float("nan")
    return {"study": study, "experiment": study_experiment(st), "controllers": ctrls, "runs": n,
            "distinct_config_hashes": len({r.config_hash for r in reqs}), "failed": failed,
            "processes": procs, "threads": n_threads, "layout": why, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "sim_s": round(sim_s, 3), "runs_per_s": round(rate, 3),
            "runs_per_cpu_s": round(n / cpu, 3) if cpu > 0 else float("nan"),
            "projected_runs": STUDY_PROJECTED_RUNS, "projected_min": round(projected_min, 2),
            "target_min": STUDY_TARGET_MIN, "load_average": [round(x, 2) for x in os.getloadavg()]}
