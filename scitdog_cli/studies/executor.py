"""Executors: a log for every planned run, reused by config hash or run now.

``execute(project, requests, out_dir, jobs=N, executor="local" | "dask")`` is the one way the
commands run experiments: a request whose config hash matches a finished, complete log in the
runs directory is reused (:class:`LogIndex`); the rest go to the executor. ``local`` is a
process pool on this machine (``spawn``; workers ignore SIGINT, the parent stops them with
SIGTERM so every running log is finished); ``dask`` sends each run to a ``dask.distributed``
cluster (:mod:`.dask_executor`). Failures come back per run, never silently dropped.
"""
from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import shutil
import signal
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..engine.batch import RobotRun, run_batch
from ..engine.recorder import git_commit
from ..engine.run import Terminated, run_resolved, sigterm_raises
from ..engine.segment import compiled_run
from ..engine.warmup import ensure_compiled
from ..errors import ScitdogError
from .clean import record_use
from .log_index import INDEX_NAME, LogIndex, read_log_header  # noqa: F401  (the executor's API)
from .plan import RunRequest


def task_for(project, req: RunRequest, log: bool = True) -> dict:
    """One run as a worker gets it: the request's :class:`~scitdog_cli.engine.resolve.ResolvedRun`
    (resolved once, by the planner; it pickles with its validated configs, so a worker needs only
    the installed package, not the project directory), the code version the log records, and
    ``log``: False = no MCAP, metrics from the in-memory signals (the batched engine; a single
    run (:func:`run_task`) always writes its log)."""
    return {"run": req.run, "code_version": current_code_version(project.root), "log": bool(log)}


def current_code_version(root: Path) -> str:
    return f"scitdog {__version__} ({git_commit(Path(root))})"


def run_task(task: dict, out_dir: str | None = None, return_log: bool = False) -> dict:
    """Run one task (:func:`task_for`): its resolved run, as given.

    ``out_dir``: where the log goes (shared storage); none: a temporary directory, and with
    ``return_log`` the log's bytes come back in the result. Never raises for a failed run:
    ``{"ok": False, "error": ...}``; SIGTERM in a pool worker ends the worker after the log is
    finished.
    """
    tmp = Path(tempfile.mkdtemp(prefix="scitdog-task-"))
    try:
        run = task["run"]
        dest = Path(out_dir) if out_dir else tmp / "runs"
        r = run_resolved(run, out_dir=dest, progress=False, code_version=task.get("code_version"))
        return task_result(r, float(run.robot.sim.timestep_s), out_dir, return_log)
    except Terminated:
        if _IN_POOL:
            os._exit(143)  # the log is finished; the parent is stopping the pool: end this worker
        raise
    except KeyboardInterrupt:
        raise
    except Exception as e:  # reported per run, the other runs continue
        return {"ok": False, "error": f"{type(e).__name__}: {e}"}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def task_result(r, timestep_s: float, out_dir: str | None, return_log: bool, logged: bool = True) -> dict:
    """The result of a task whose run finished as ``r`` (:class:`.run.RunResult`), as the
    executors hand it back: its log (a path under ``out_dir``, or with ``return_log`` and no
    ``out_dir`` the log's bytes; ``logged`` False: metrics from memory, no log), metrics and
    sizes."""
    out = {"ok": True, "log": str(r.log) if logged and out_dir else None, "log_name": r.log.name if logged else None,
           "wall_s": r.wall_s, "config_hash": r.config_hash, "metrics": r.metrics, "sim_s": r.duration_s,
           "timestep_s": timestep_s}
    if return_log and logged and not out_dir:
        out["log_bytes"] = r.log.read_bytes()
    return out


def run_batch_tasks(items: list[tuple[int, dict]], out_dir: str | None = None, threads: int = 1,
                    return_log: bool = False, lockstep: bool = False) -> tuple[list[tuple[int, dict]], dict]:
    """Run many tasks in this process through the batched engine (:func:`.batch.run_batch`,
    ``threads`` threads); returns ``[(index, result)]`` (each result as :func:`run_task`'s) and
    the batch's statistics. Tasks with ``log`` write their MCAP to ``out_dir`` (none: a
    temporary directory, the bytes in the result with ``return_log``), the others keep their
    signals in memory. Never raises for a failed run; SIGTERM ends every run with its log
    finished (in a pool worker, then the worker)."""
    tmp = Path(tempfile.mkdtemp(prefix="scitdog-batch-"))
    dest = Path(out_dir) if out_dir else tmp / "runs"
    try:
        with sigterm_raises("the logs were finished"):
            robots = [RobotRun(t["run"], log=bool(t.get("log", True)), out_dir=dest, code_version=t.get("code_version"))
                      for _, t in items]
            results, stats = run_batch(robots, threads, lockstep=lockstep)
            out = [(i, task_result(rr.result, rr.timestep_s, out_dir, return_log, bool(t.get("log", True)))
                    if rr.ok else {"ok": False, "error": rr.error}) for (i, t), rr in zip(items, results, strict=True)]
        return out, stats
    except Terminated:
        if _IN_POOL:
            os._exit(143)  # the logs are finished; the parent is stopping the pool: end this worker
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def batches(tasks: list, jobs: int, batch: int) -> list[list]:
    """``tasks`` in groups of at most ``batch``, at least one per worker (``jobs``), dealt
    round-robin so that each group gets long and short runs alike (the executor sorts the
    tasks longest first)."""
    n = len(tasks)
    if n == 0:
        return []
    k = max(-(-n // max(1, int(batch))), min(max(1, int(jobs)), n))
    return [tasks[g::k] for g in range(k)]


_IN_POOL = False


def _worker_init() -> None:
    """Workers ignore SIGINT: Ctrl-C reaches the parent, which stops them with SIGTERM (the runner
    then finishes each log with an event) instead of every worker printing a traceback."""
    global _IN_POOL
    _IN_POOL = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_call(args):
    i, task, out_dir = args
    return i, run_task(task, out_dir)


def _pool_batch(args):
    items, out_dir, threads, lockstep = args
    return run_batch_tasks(items, out_dir, threads, lockstep=lockstep)


#: robots per batch (one process) by default: ``sweep``, ``compare``, ``report``, ``results``
DEFAULT_BATCH = 32


# ---------------------------------------------------------------------------- executors
class LocalExecutor:
    """Runs tasks here: in this process (``jobs == 1``) or a ``spawn`` pool of ``jobs`` workers.

    ``batch > 1``: the tasks go in groups of up to ``batch`` robots (:func:`batches`, at least
    one group per worker), each group one batched run (:func:`run_batch_tasks`, ``threads``
    threads; ``lockstep``: see :func:`.batch.run_batch`) in one worker process; ``batch == 1``:
    one run per task (:func:`run_task`).
    One signal policy: the workers ignore SIGINT; on Ctrl-C or any error the parent terminates
    the pool (SIGTERM: every running log is finished with an event) and re-raises.
    ``stats``: the statistics of every batch run (:func:`.batch.run_batch`).
    """

    name = "local"

    def __init__(self, jobs: int = 2, batch: int = 1, threads: int | None = 1, lockstep: bool = False):
        self.jobs = max(1, int(jobs))
        self.batch, self.lockstep = max(1, int(batch)), bool(lockstep)
        #: threads per batch; None: :meth:`layout` chooses
        self.threads = None if threads is None else max(1, int(threads))
        self.stats: list[dict] = []

    def layout(self, tasks: list[tuple[int, dict]] | None) -> tuple[int, int, str]:
        """``(processes, threads per process, why)`` for the batched runs of ``tasks``. With
        ``threads`` given: ``jobs`` processes of that many threads. Else measured
        (docs/BENCHMARKS.md, issue 25): runs that tick in compiled segments
        (:func:`~scitdog_cli.engine.segment.compiled_run`) hold the GIL only between segments,
        and one process with a thread per core beat one process per core (``sweep_vs_raw_core``
        1.64-1.70 against 1.21-1.41 at 64 robots: no worker start, imports or model compiles
        per process); runs that tick in Python hold it every tick, and processes win."""
        if self.threads is not None:
            return self.jobs, self.threads, "as asked"
        if self.jobs > 1 and tasks and all(compiled_run(t["run"]) for _, t in tasks):
            return 1, self.jobs, "compiled segments: threads share one process"
        return self.jobs, 1, "the ticks run in Python: one process per core"

    def describe(self, n_tasks: int, tasks: list[tuple[int, dict]] | None = None) -> str:
        """How ``n_tasks`` runs (``tasks``, when known) will be run, for the command's note."""
        if self.batch > 1 and n_tasks:
            jobs, threads, why = self.layout(tasks)
            groups = len(batches(list(range(n_tasks)), jobs, self.batch))
            procs = 1 if groups == 1 or jobs <= 1 else min(jobs, groups)
            return (f"batched engine, {procs} process{'es' if procs != 1 else ''} x {threads} "
                    f"thread{'s' if threads != 1 else ''}, up to {self.batch} robots per batch ({why}; "
                    "docs/BENCHMARKS.md)")
        procs = 1 if n_tasks <= 1 or self.jobs <= 1 else min(self.jobs, n_tasks)
        return f"one process per run, {procs} at a time"

    def run(self, tasks: list[tuple[int, dict]], out_dir: Path):
        """Yield ``(index, result)`` as the runs finish."""
        if self.batch > 1 and tasks:
            yield from self._run_batches(tasks, out_dir)
            return
        if len(tasks) <= 1 or self.jobs <= 1:
            for i, t in tasks:
                yield i, run_task(t, str(out_dir))
            return
        yield from _pool_results(min(self.jobs, len(tasks)), _pool_call, [(i, t, str(out_dir)) for i, t in tasks])

    def _run_batches(self, tasks, out_dir: Path):
        jobs, threads, _ = self.layout(tasks)
        groups = batches(tasks, jobs, self.batch)
        if len(groups) == 1 or jobs <= 1:
            for g in groups:
                res, st = run_batch_tasks(g, str(out_dir), threads, lockstep=self.lockstep)
                self.stats.append(st)
                yield from res
            return
        for res, st in _pool_results(min(jobs, len(groups)), _pool_batch,
                                     [(g, str(out_dir), threads, self.lockstep) for g in groups]):
            self.stats.append(st)
            yield from res


def _pool_results(n_procs: int, fn, args: list):
    """``fn(a)`` for every ``a`` of ``args`` in ``n_procs`` spawned worker processes, results as
    they finish; the pool is terminated on any error or interrupt."""
    pool = mp.get_context("spawn").Pool(n_procs, initializer=_worker_init)
    try:
        yield from pool.imap_unordered(fn, args)
    except BaseException:
        pool.terminate()
        pool.join()
        raise
    pool.close()
    pool.join()


def make_executor(name: str = "local", *, jobs: int = 2, scheduler: str | None = None, batch: int = 1,
                  threads: int | None = None):
    """The executor called ``name``: ``local`` (default) or ``dask`` (needs ``scheduler``);
    ``batch`` robots per batched run (1 = one process per run), ``threads`` per batch (None:
    the local executor's :meth:`LocalExecutor.layout`, one on dask)."""
    if name == "local":
        return LocalExecutor(jobs, batch, threads)
    if name == "dask":       # by name: dask_executor builds on this module (no import circle)
        DaskExecutor = importlib.import_module(f"{__package__}.dask_executor").DaskExecutor

        return DaskExecutor(scheduler, batch=batch, threads=threads or 1)

    raise ScitdogError(f"--executor {name!r}: expected local or dask")


class RunProgress:
    """A rich progress bar on stderr (a plain line per run when stderr is not a terminal)."""

    def __init__(self, total: int, enabled: bool = True, quiet_lines: bool = False):
        self.total, self.n = total, 0
        self.p = None
        self.lines = enabled and not quiet_lines
        if enabled and total > 0 and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.p = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                              TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self.p.start()
            self.task = self.p.add_task("runs", total=total)
            self.lines = False

    def done(self, label: str, wall: float | None, error: str | None = None) -> None:
        self.n += 1
        if self.p is not None:
            self.p.update(self.task, advance=1, description=f"done {label}")
            if error:
                self.p.console.print(f"[red]failed[/] {label}: {error}")
        elif self.lines:
            msg = f"[{self.n}/{self.total}] {label}: " + (f"FAILED: {error}" if error else f"{wall:.1f} s")
            print(msg, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.p is not None:
            self.p.stop()
            self.p = None


@dataclass
class Outcome:
    request: RunRequest
    log: Path | None
    reused: bool
    wall_s: float | None = None
    error: str | None = None
    metrics: dict | None = None          # as the worker computed them (fresh runs)
    sim_s: float | None = None
    physics_steps: int | None = None


def execute(project, requests: list[RunRequest], out_dir: Path, *, reuse: bool = True, jobs: int = 2,
            progress: bool = True, quiet: bool = False, code_version: str | None = None,
            note: Callable[[str], None] | None = None, executor: str = "local",
            scheduler: str | None = None, batch: int = DEFAULT_BATCH, threads: int | None = None,
            logs: bool = True, on_outcome: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """A log for every request: reused when a complete one with the same config hash exists
    (and, if ``code_version`` is given, written by that code version), else run by the
    executor (``local`` process pool of ``jobs`` workers, or ``dask`` at ``scheduler``).

    ``batch``: the runs still missing go to the batched engine in groups of up to ``batch``
    robots per process (``threads`` threads each; :mod:`.batch`); ``batch=1`` is one process
    per run. ``logs=False`` (batched runs only): no MCAP, metrics from memory (``Outcome.log``
    None), for a sweep that keeps no logs. ``on_outcome``: called with each run's outcome as
    it comes back (runs that are run, not reused), e.g. to store it at once so that a killed
    study keeps what finished."""
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    index = LogIndex(out_dir).scan() if reuse else None
    outcomes: dict[int, Outcome] = {}
    todo: list[int] = []
    seen: dict[str, int] = {}
    for i, r in enumerate(requests):
        if r.config_hash in seen:  # the same run asked twice: run it once
            continue
        seen[r.config_hash] = i
        hit = index.find(r.config_hash, code_version) if index is not None else None
        if hit is not None:
            outcomes[i] = Outcome(r, hit, True)
        else:
            todo.append(i)
    if note and index is not None:
        note(f"{len(seen)} runs: reusing {len(outcomes)} logs from {out_dir} (same config hash), running {len(todo)}")
    todo.sort(key=lambda i: -requests[i].duration_s)  # longest first: the workers finish together
    if todo and executor == "local":     # compile the kernels once here, not in every worker at once

        ensure_compiled(project, note if not quiet else None)
    ex = make_executor(executor, jobs=jobs, scheduler=scheduler, batch=batch, threads=threads)
    tasks = [(i, task_for(project, requests[i], log=logs or batch <= 1)) for i in todo]
    if note and todo and hasattr(ex, "describe"):
        desc = ex.describe(len(todo), tasks) if isinstance(ex, LocalExecutor) else ex.describe(len(todo))
        note(f"running {len(todo)} on the {ex.name} executor: {desc}")
    bar = RunProgress(len(todo), enabled=progress, quiet_lines=quiet)
    try:
        for i, res in ex.run(tasks, out_dir):
            r = requests[i]
            outcomes[i] = _outcome(r, res)
            if on_outcome is not None:
                on_outcome(outcomes[i])
            bar.done(r.label + f" [{r.experiment}]", res.get("wall_s"), res.get("error"))
    finally:
        bar.close()
    if index is not None:
        for o in outcomes.values():
            if o.log is not None and not o.reused and o.log.exists():
                index.add(o.log)
        index.save()

    record_use(out_dir, [o.log for o in outcomes.values() if o.log is not None])
    result = []
    for i, r in enumerate(requests):
        o = outcomes.get(i) or outcomes[seen[r.config_hash]]
        result.append(o if o.request is r else Outcome(r, o.log, bool(o.log), o.wall_s, o.error,
                                                       o.metrics, o.sim_s, o.physics_steps))
    return result


def _outcome(r: RunRequest, res: dict) -> Outcome:
    if res.get("ok"):
        steps = int(round(res["sim_s"] / res["timestep_s"])) if res.get("timestep_s") else None
        return Outcome(r, Path(res["log"]) if res.get("log") else None, False, res.get("wall_s"), None,
                       res.get("metrics"), res.get("sim_s"), steps)
    return Outcome(r, None, False, None, res.get("error", "failed"))
