"""The batched simulation engine: many independent robots in one process, split over threads.

A sweep or a study is hundreds of short, independent simulation runs. Run one per process and
each run pays its own interpreter, imports, model compile and, above all, a core held by its
Python control loop. :func:`run_batch` runs N robots (different gains, peaks, seeds, even
different experiments) in ONE process:

* each robot is exactly the set of objects a single run uses, built by the same functions
  (:func:`~scitdog_cli.engine.run.build_run`, :func:`~scitdog_cli.engine.run.start_run`):
  its own ``MjModel``/``MjData`` (the sim backend toggles ``model.opt.disableflags`` inside
  ``apply_action``, so robots never share a model), controller, firmware model, hooks and
  recorder; its physics and control are therefore bit-identical to its single run;
* the robots are split over ``threads`` worker threads, each owning a fixed chunk (no
  per-step barrier: the chunks share nothing); a thread runs its robots one after the other
  (default) or in lockstep (``lockstep=True``: one 1 kHz tick of every robot of the chunk,
  then the next tick; :meth:`_Robot.tick` is the body of
  :func:`~scitdog_cli.engine.run.tick_loop` either way). Nothing is shared per tick, so the
  order changes no result; lockstep measured 8-10 % more CPU per robot on the unfused tick
  (16 robots' working sets do not stay in cache), so it is the option a per-tick batched call
  (a vectorised kernel over the robots, ``mujoco.rollout``) would need, not the default.
  MuJoCo's Python bindings release the GIL in ``mj_step1``/``mj_step2`` and the numba kernels
  are ``nogil``, so one thread's physics runs while another runs its Python; the Python part
  of a robot-tick holds the GIL, which bounds what threads add (docs/BENCHMARKS.md);
* a robot whose hooks end the run (the impact protocol's ``hooks.done``) or that fails
  (diverges, raises) is finished and dropped from its chunk; the others go on. Its error is
  its own result (a failed run), exactly as a single run's;
* metrics: without a log, from the in-memory signals
  (:class:`~scitdog_cli.engine.recorder.MemoryRecorder`: the arrays the MCAP would hold, the
  same :class:`~scitdog_cli.experiments.base.LogView`, no file written or read); with a log,
  each robot writes its own MCAP through the run's own :class:`~scitdog_cli.engine.recorder.Recorder`
  (identical to a single run's log: replay and reuse by config hash work on it) and its
  metrics are read back from that file as ``scitdog run`` does.

``mujoco.rollout`` (a persistent thread pool stepping many ``MjData`` in one call) was
measured as the physics engine of a batch and not used: the firmware needs the plant at every
physics step (the RL winding's back-EMF uses the rotor speed of the step, and the current
noise and PI act per firmware tick), so a call could carry at most one step per robot, where
the pool's per-call overhead dominates; and rollout does not hand back ``qacc_warmstart``, so
a robot's next step would start the solver from another warm start than its single run
(results would differ by solver tolerance, not rounding). See docs/BENCHMARKS.md.

Signals: SIGTERM/SIGINT reach the main thread, which sets a stop flag; every chunk then ends
its robots' runs as a single run ends on that signal (the log finished with an event) and the
exception is re-raised.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .recorder import MemoryRecorder
from .resolve import ResolvedRun
from .run import (
    RunResult,
    RunSetup,
    Terminated,
    Ticker,
    build_run,
    close_run,
    log_view,
    metrics_from_log,
    metrics_of_view,
    record_failure,
    run_result,
    start_run,
)


@dataclass
class RobotRun:
    """One robot of a batch: a resolved run (:class:`~scitdog_cli.engine.resolve.ResolvedRun`,
    as :func:`~scitdog_cli.engine.run.run_resolved` takes it).

    ``log``: write its MCAP into ``out_dir`` (metrics read back from it); else metrics from memory.
    """

    run: ResolvedRun
    log: bool = False
    out_dir: Path | None = None
    code_version: str | None = None


@dataclass
class RobotResult:
    """What became of one robot: its :class:`RunResult` or its error (a failed run)."""

    result: RunResult | None = None
    error: str | None = None
    timestep_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None and self.result is not None


def rss_bytes() -> int:
    """The process's resident set size now (Linux ``/proc/self/statm``; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


class _Robot:
    """One robot's run in a batch: its :class:`~scitdog_cli.engine.run.RunSetup` and loop state."""

    def __init__(self, spec: RobotRun):
        self.spec = spec
        self.s: RunSetup | None = None
        self.out = RobotResult()
        self.n_ticks = 0
        self.t0 = 0.0

    def build(self) -> bool:
        """Build and start the run (a failure is this robot's result); True if it is running."""
        sp = self.spec
        try:
            self.s = s = build_run(sp.run, out_dir=sp.out_dir, log_enabled=True, progress=False,
                                   recorder=None if sp.log else MemoryRecorder)
        except Exception as e:
            self.out.error = f"{type(e).__name__}: {e}"
            return False
        self.out.timestep_s = float(sp.run.robot.sim.timestep_s)
        self.t0 = time.perf_counter()
        try:
            start_run(s, sp.code_version)
        except Exception as e:
            self.fail(e)
            return False
        self.n_ticks = s.n_ticks
        self.k = 0
        try:
            self.ticker = Ticker(s.backend, s.world, s.ctrl, s.hooks, s.rec, s.obs, s.n_ticks)
        except Exception as e:
            self.fail(e)
            return False
        return self.n_ticks > 0 or self.finish(0)

    def step(self) -> bool:
        """This robot's next ticks (:meth:`~scitdog_cli.engine.run.Ticker.advance`: a compiled
        segment, or one tick, as a single run ticks); True when the run is over."""
        self.k, over = self.ticker.advance(self.k)
        return over

    def finish(self, n_done: int) -> bool:
        """The run is over after ``n_done`` ticks: finish its log, compute its metrics, free it."""
        s = self.s
        try:
            assert s is not None            # built, not finished
            s.rec.finish(n_done, s.n_ticks)
        except Exception as e:
            self.fail(e)
            return False
        try:
            close_run(s)
            wall = time.perf_counter() - self.t0
            if self.spec.log:
                metrics, crit, run = metrics_from_log(s.path)
                view = log_view(run)
            else:
                view = s.rec.view()
                metrics, crit = metrics_of_view(view, s.path)
                s.rec.release()
            self.out.result = run_result(s, n_done, wall, metrics, crit, view=view)
        except Exception as e:
            self.out.error = f"{type(e).__name__}: {e}"
        self.s = None            # the robot's model, data and signals can go
        return False

    def fail(self, e: BaseException) -> None:
        """End the run on an error, as ``run_experiment`` does: an event in the log, the log
        finished; the error is this robot's result."""
        s = self.s
        self.out.error = f"{type(e).__name__}: {e}"
        if s is None:
            return
        try:
            record_failure(s.rec, e)
        finally:
            try:
                close_run(s)
            except Exception:
                pass
            self.s = None


def _drive(chunk: list[_Robot], stop: threading.Event, why: list, sample=None, lockstep: bool = False) -> None:
    """One worker thread: tick its robots in lockstep until every one is over (or ``stop``:
    each run then ends as on the signal in ``why``). ``lockstep=False``: one robot's whole run
    after the other (same results; measured 8-10 % less CPU on the unfused tick, the working
    set of one robot staying in cache)."""
    active = [r for r in chunk if r.s is not None]
    if not lockstep:
        for r in active:
            r.t0 = time.perf_counter()          # its wall time: from its first tick
            _drive([r], stop, why, sample, lockstep=True)
        return
    k = 0
    while active:
        if stop.is_set():
            for r in active:
                r.fail(why[0] if why else Terminated("terminated: the batch was stopped"))
            return
        nxt = []
        for r in active:
            try:
                over = r.step()
            except Exception as e:
                r.fail(e)
                continue
            if over:
                r.finish(r.k)
            else:
                nxt.append(r)
        active = nxt
        k += 1
        if sample is not None and k % 250 == 0:
            sample()


def run_batch(robots: list[RobotRun], threads: int = 1, lockstep: bool = False) -> tuple[list[RobotResult], dict]:
    """Run every robot (:class:`RobotRun`) in this process on ``threads`` threads; returns one
    :class:`RobotResult` per robot, in order, and the batch's statistics (robots, threads,
    wall time, CPU time of the process (every thread), physics steps, the builds' time,
    resident memory before, after the first robot was built (the one-time costs: imports,
    compiled kernels) and at its sampled peak).

    Default: the main thread builds the robots one after the other (config parsing and lazy
    tables are not thread-safe) and hands each to a queue as soon as it is built; each worker
    thread takes the next robot and runs its whole run (compiled segments release the GIL, so
    the builds overlap the runs and no thread idles while another has robots left).
    ``build_s``: the time before the first robot could start (the rest of the building
    overlaps); ``build_total_s``: all of it. ``lockstep``: every robot built first, then fixed
    chunks, every robot of a chunk one tick after the other (see :func:`_drive`)."""
    rs = [_Robot(r) for r in robots]
    threads = max(1, min(int(threads), len(rs) or 1))
    if lockstep:
        return _run_lockstep(rs, threads)
    rss0 = rss_bytes()
    cpu0 = time.process_time()
    t_start = time.perf_counter()
    peak = [rss0]

    def sample():
        peak[0] = max(peak[0], rss_bytes())

    stop = threading.Event()
    why: list[BaseException] = []
    done = [threading.Event() for _ in range(threads)]
    todo: queue.SimpleQueue[_Robot | None] = queue.SimpleQueue()

    def work(i):
        try:
            while True:
                r = todo.get()
                if r is None:
                    return
                if stop.is_set():
                    r.fail(why[0] if why else Terminated("terminated: the batch was stopped"))
                    continue
                _drive([r], stop, why, sample if i == 0 else None, lockstep=False)
        finally:
            done[i].set()

    workers = [threading.Thread(target=work, args=(i,), daemon=True, name=f"scitdog-batch-{i}")
               for i in range(threads)]
    for w in workers:
        w.start()
    rss1 = rss0
    t_first = t_build = 0.0
    queued: set[int] = set()
    try:
        for j, r in enumerate(rs):
            tb = time.perf_counter()
            r.build()
            t_build += time.perf_counter() - tb
            if j == 0:
                rss1 = rss_bytes()      # after the one-time costs (imports, compiled kernels)
                t_first = time.perf_counter() - t_start
            if r.s is not None:
                queued.add(j)
                todo.put(r)
        for _ in workers:
            todo.put(None)
        _wait_all(done)
    except BaseException as e:          # a signal: every run ends with its log finished, then it goes on
        why.append(e)
        stop.set()
        for j, r in enumerate(rs):      # built, not handed to a worker yet
            if j not in queued and r.s is not None:
                r.fail(e)
        for _ in workers:
            todo.put(None)
        _wait_all(done)
        raise
    for w in workers:
        w.join()
    sample()
    wall = time.perf_counter() - t_start
    return _results(rs, threads, False, wall, time.process_time() - cpu0, t_first, t_build, rss0, rss1, peak[0])


def _run_lockstep(rs: list[_Robot], threads: int) -> tuple[list[RobotResult], dict]:
    """:func:`run_batch` with ``lockstep``: every robot built first, then fixed chunks."""
    chunks = [rs[i::threads] for i in range(threads)]     # fixed chunks; robots sorted longest first stay spread
    rss0 = rss_bytes()
    cpu0 = time.process_time()
    t_build = time.perf_counter()
    rss1 = rss0
    try:
        for j, r in enumerate(rs):      # here, not in the threads: config parsing and lazy tables are not thread-safe
            r.build()
            if j == 0:
                rss1 = rss_bytes()      # after the one-time costs (imports, compiled kernels)
    except BaseException as e:          # a signal while building: finish the logs already open
        for r in rs:
            if r.s is not None:
                r.fail(e)
        raise
    t_build = time.perf_counter() - t_build
    peak = [rss_bytes()]

    def sample():
        peak[0] = max(peak[0], rss_bytes())

    stop = threading.Event()
    why: list[BaseException] = []
    done = [threading.Event() for _ in chunks]

    def work(i, chunk):
        try:
            _drive(chunk, stop, why, sample if i == 0 else None, True)
        finally:
            done[i].set()

    t0 = time.perf_counter() - t_build
    workers = [threading.Thread(target=work, args=(i, c), daemon=True, name=f"scitdog-batch-{i}")
               for i, c in enumerate(chunks)]
    try:
        for w in workers:
            w.start()
        _wait_all(done)
    except BaseException as e:
        why.append(e)
        stop.set()            # every chunk finishes its robots' logs, then the signal goes on
        _wait_all(done)
        raise
    for w in workers:
        w.join()
    sample()
    wall = time.perf_counter() - t0
    return _results(rs, threads, True, wall, time.process_time() - cpu0, t_build, t_build, rss0, rss1, peak[0])


def _wait_all(done: list[threading.Event]) -> None:
    """Wait until every worker has set its event. The main thread waits on Events, not on
    Thread.join: a signal handler raising inside join() can leave the thread marked as
    finished while it still runs (CPython 3.11)."""
    for d in done:
        while not d.wait(0.2):
            pass


def _results(rs: list[_Robot], threads: int, lockstep: bool, wall: float, cpu: float, t_first: float,
             t_build: float, rss0: int, rss1: int, peak: int) -> tuple[list[RobotResult], dict]:
    out = [r.out for r in rs]
    steps = sum(int(round(o.result.duration_s / o.timestep_s)) for o in out
                if o.ok and o.result is not None and o.timestep_s > 0)
    stats = {"robots": len(rs), "threads": threads, "lockstep": bool(lockstep), "wall_s": wall, "cpu_s": cpu,
             "build_s": t_first, "build_total_s": t_build, "physics_steps": steps,
             "failed": sum(1 for o in out if not o.ok),
             "rss_before_MB": rss0 / 2 ** 20, "rss_after_first_MB": rss1 / 2 ** 20, "rss_peak_MB": peak / 2 ** 20}
    return out, stats
