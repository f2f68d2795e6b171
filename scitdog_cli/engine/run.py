"""Run one experiment with one controller on a backend, record everything to MCAP, measure.

The engine (:func:`tick_loop`) is the same for every backend: ``hooks.before -> controller.step
-> backend.apply_action -> hooks.after -> recorder``. The backend comes from :mod:`.assembly`,
the controller and hooks from the experiment type, the log from :class:`.recorder.Recorder`
(finished on normal exit, errors, SIGINT and SIGTERM). Metrics are then computed from the
finished file itself, by the same function ``scitdog replay`` uses.
"""
from __future__ import annotations

import contextlib
import json
import re
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import Project
from ..control.contact import contact_detection_stats
from ..errors import HardwareFault, OperatorStop, ScitdogError, SimulationDiverged
from ..experiments.base import LogView, evaluate_criteria
from ..logs.reader import read_run
from ..registry import experiment_type
from .assembly import assemble
from .guard import RunGuard, Terminated, ThreadFailed
from .recorder import Recorder
from .resolve import ResolvedRun, controller_spec, resolve, run_params
from .segment import BEFORE as SEG_BEFORE
from .segment import CTRL_ERROR as SEG_CTRL_ERROR
from .segment import DIVERGED as SEG_DIVERGED
from .segment import END as SEG_END
from .segment import EVENTS as SEG_EVENTS
from .segment import I_ARG, I_K, Segment
from .segment import LIMIT as SEG_LIMIT
from .segment import SETTLE as SEG_SETTLE
from .verdict import results_md_of, strict_ok, verdict

__all__ = ["Terminated", "ThreadFailed", "RunGuard", "ResolvedRun", "controller_spec", "resolve", "run_experiment",
           "run_params", "run_resolved", "sigterm_raises", "tick_loop"]


@contextlib.contextmanager
def sigterm_raises(what: str = "the log was finished"):
    """While the block runs, SIGTERM raises :class:`Terminated` (``"terminated by SIGTERM;
    <what>"``) so that the runs' ``finally`` clauses finish their logs; the previous handler is
    restored after. Outside the main thread (no signal handlers there) the block runs as is."""
    def _on_term(signum, frame):
        raise Terminated(f"terminated by SIGTERM; {what}", signal.SIGTERM)

    try:
        old = signal.signal(signal.SIGTERM, _on_term)
    except ValueError:  # not in the main thread
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


@dataclass
class RunResult:
    experiment: str
    experiment_type: str
    controller: str
    log: Path
    metrics: dict[str, float]
    criteria: dict[str, dict]
    params: dict
    duration_s: float
    wall_s: float
    config_hash: str
    variant: str = ""
    events: list = field(default_factory=list)
    #: :func:`.verdict.verdict`: did the experiment happen, caveats, failed criteria explained
    verdict: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Every criterion of the experiment file holds (see :attr:`status` for whether the
        experiment happened at all)."""
        return all(c["pass"] for c in self.criteria.values())

    @property
    def status(self) -> str:
        """``pass``, ``FAIL`` or what did not happen (``no push``, ``ended early``, ...)."""
        return self.verdict.get("status", "pass" if self.passed else "FAIL")

    @property
    def strict_ok(self) -> bool:
        """What ``--strict`` accepts: passed, happened, no warning that changes the result."""
        return strict_ok(self.verdict) if self.verdict else self.passed

    def to_dict(self) -> dict:
        void = set(self.verdict.get("void", ()))
        metrics = {k: (None if k in void else v) for k, v in self.metrics.items()}
        return {"experiment": self.experiment, "type": self.experiment_type, "controller": self.controller,
                "variant": self.variant, "log": str(self.log), "params": self.params,
                "duration_s": self.duration_s, "wall_s": round(self.wall_s, 3),
                "realtime_factor": round(self.duration_s / self.wall_s, 3) if self.wall_s > 0 else None,
                "config_hash": self.config_hash, "metrics": metrics, "criteria": self.criteria,
                "passed": self.passed, "status": self.status, "verdict": self.verdict}


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.\-]+", "-", s).strip("-")


# ------------------------------------------------------------------------------- setup
def controller_from_configs(robot, exp, spec):
    """The outer-loop controller of experiment ``exp`` with resolved controller ``spec`` (the
    experiment type wires trajectory and task force), the type looked up by name: ``scitdog replay
    --rerun`` builds it from a log's configs (a run builds it from its resolved type)."""
    return experiment_type(exp.type).controller(robot, exp, spec)


# ------------------------------------------------------------------------------- running
def default_out_path(out_dir: Path, exp_name: str, controller: str, params: dict, chash: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    ptxt = "_".join(f"{k}{v:g}" if isinstance(v, float) else f"{k}{v}" for k, v in params.items())
    name = "_".join(x for x in (stamp, exp_name, controller, ptxt, chash) if x)
    return out_dir / f"{_slug(name)}.mcap"


@dataclass
class RunSetup:
    """One run, built (:func:`build_run`) from its :class:`~.resolve.ResolvedRun` and started
    (:func:`start_run`): everything the tick loop drives and everything its result names.
    ``scitdog run`` builds one; the batched engine (:mod:`.batch`) builds one per robot with
    the same functions."""

    run: ResolvedRun
    path: Path
    rec: Any
    asm: Any
    ctrl: Any
    n_ticks: int
    world: Any = None
    hooks: Any = None
    obs: Any = None

    @property
    def backend(self):
        return self.asm.backend

    @property
    def use_can(self) -> bool:
        return self.run.use_can


def build_run(run: ResolvedRun, *, out_dir: Path | None = None, out_path: Path | None = None,
              log_inner: bool | None = None, log_enabled: bool = True, live_port: int | None = None,
              profiler=None, progress: bool = False, recorder=None) -> RunSetup:
    """The objects of resolved run ``run``, constructed, not started: controller, recorder,
    backend. ``recorder``: a callable with :class:`.recorder.Recorder`'s constructor signature
    (default ``Recorder``; the batched engine passes the in-memory one)."""
    project, exp = run.project, run.exp
    robot = project.robot
    ctrl = run.etype.controller(robot, exp, run.spec)     # the type wires trajectory and task force
    opts = dict(run.backend_opts or {})
    limit = opts.get("torque_limit_Nm")
    if limit is not None and hasattr(ctrl, "limit_torque"):    # bring-up: the controller clamps too
        ctrl.limit_torque(float(limit))
    out_dir = Path(out_dir) if out_dir else project.data_dir / "runs"   # ./data or $SCITDOG_DATA
    out_dir.mkdir(parents=True, exist_ok=True)
    path = Path(out_path) if out_path else default_out_path(out_dir, exp.name, run.cname, dict(run.params),
                                                             run.config_hash)
    n_sub = int(round(robot.inner_loop.rate_hz / robot.outer_loop.rate_hz))
    dt = 1.0 / float(robot.outer_loop.rate_hz)
    rec = (recorder or Recorder)(path, enabled=log_enabled, flush_every_s=exp.log.flush_every_s,
                                 tf_rate_hz=exp.log.tf_rate_hz, dt_s=dt, n_sub=n_sub, use_can=run.use_can,
                                 log_inner=exp.log.inner if log_inner is None else log_inner,
                                 live_port=live_port, progress=progress)
    asm = assemble(project, exp, seed=run.seed, backend_opts=opts if run.use_can else None,
                   frame_logger=rec.frame_logger, profiler=profiler)
    n_ticks = int(round(run.duration_s / asm.backend.dt_outer_s))
    return RunSetup(run, path, rec, asm, ctrl, n_ticks)


def start_run(s: RunSetup, code_version: str | None = None) -> None:
    """Open the backend (CAN: the buses), put the robot in its start state, reset the
    controller, open the log (metadata, channels), build the experiment's hooks; sets
    ``s.world``, ``s.obs``, ``s.hooks``."""
    r = s.run
    exp, rec, backend, use_can = r.exp, s.rec, s.backend, s.use_can
    duration = r.duration_s
    if use_can:           # the log exists before the buses are opened: a refused link is in it too
        rec.open_for_hardware(bool(getattr(backend, "simulate_motors", False)))
    s.asm.open(exp)
    s.world = world = s.asm.world
    s.obs = obs = backend.initialize()
    s.ctrl.reset(obs)
    rec.open(project=r.project, exp=exp, exp_raw=r.exp_raw, cname=r.cname, spec=r.spec, resolved=r.resolved,
             chash=r.config_hash, seed=r.seed, backend=backend, world=world, ctrl=s.ctrl, variant=r.variant,
             code_version=code_version)
    if use_can:           # bus state changes, bus-off restarts, --realtime: events in the log
        backend.on_event = lambda level, msg: rec.event(backend.obs.t_s, level, msg)
    rec.event(0.0, "INFO", f"start: {exp.name} / {r.cname}{' / ' + r.variant if r.variant else ''}, "
                           f"{duration:g} s, seed {r.seed}, config {r.config_hash}")
    etype = r.etype
    s.hooks = etype.hooks(exp, world, r.robot, ctrl=s.ctrl, event=rec.event, dt_s=backend.dt_outer_s,
                          label=r.cname)
    note = etype.duration_note(exp, duration)
    if note:     # a risk, not a fact: whether the protocol fitted is the verdict's (requirements)
        rec.event(0.0, "WARNING", note)


def record_failure(rec, e: BaseException) -> None:
    """The last event of a run that ends with an error or a signal (the log is then finished)."""
    if isinstance(e, SimulationDiverged):
        rec.fatal("FATAL", f"simulation diverged: {e}")
    elif isinstance(e, HardwareFault):
        rec.fatal("FATAL", f"hardware fault, motors stopped: {e}")
    elif isinstance(e, OperatorStop):
        rec.fatal("ERROR", f"operator stop, motors stopped: {e}")
    elif isinstance(e, KeyboardInterrupt):
        rec.fatal("ERROR", "interrupted (SIGINT): run stopped early")
    elif isinstance(e, Terminated):
        rec.fatal("ERROR", f"stopped early: {e}")
    elif isinstance(e, ThreadFailed):
        rec.fatal("FATAL", f"run failed: {e}")
    else:
        rec.fatal("FATAL", f"run failed: {type(e).__name__}: {e}")


def close_run(s: RunSetup) -> None:
    """Stop the backend (CAN: zero torque, exit motor mode) and finish the log; always called."""
    try:
        s.backend.shutdown()
    finally:
        s.rec.close(s.backend, s.hooks.protocol if s.hooks is not None else {})


def run_result(s: RunSetup, n_done: int, wall: float, metrics: dict | None = None, crit: dict | None = None,
               events: bool = True, view: LogView | None = None) -> RunResult:
    """The :class:`RunResult` of a finished run (``n_done`` ticks; the protocol may end a run
    before ``duration_s``); ``view``, the signals its metrics came from, gives its verdict."""
    duration = n_done * s.backend.dt_outer_s
    ev = [{"t_s": t, "level": lv, "message": m, "name": n} for t, lv, m, n in s.rec.events] if events else []
    r = s.run
    v = verdict(view, metrics or {}, crit or {}, results_md=results_md_of(r.project)) if view is not None else {}
    return RunResult(r.exp.name, r.exp.type, r.cname, s.path, metrics or {}, crit or {}, dict(r.params), duration,
                     wall, r.config_hash, r.variant, events=ev, verdict=v)


def run_experiment(project: Project, exp_name: str, controller: str | None, *, overrides=(),
                   out_dir: Path | None = None, out_path: Path | None = None, seed: int | None = None,
                   ci: bool = False, progress: bool = True, wire_comp: bool | None = None,
                   log_inner: bool | None = None, log_enabled: bool = True,
                   backend_opts: dict | None = None, code_version: str | None = None,
                   live_port: int | None = None, profiler=None) -> RunResult:
    """Run ``exp_name`` with ``controller``; write one MCAP; return metrics read back from it.

    ``backend_opts`` selects the CAN backend instead of the simulation: ``{'can_config': path,
    'interface': 'virtual', 'simulate_motors': False | True | 'thread', 'plant': 'mujoco' |
    'paper'}``. With simulated motors the simulated world (ground truth, 5 kHz firmware signals,
    press plate) is the one behind the boards; on hardware there is no ground truth.
    ``code_version``: what the log records as the code that made it (default: this package's
    version and the project checkout's git commit; executors pass the planning side's).
    ``live_port`` serves the log's channels over the Foxglove WebSocket protocol while it is
    written (:mod:`scitdog_cli.logs.live`; 0 = any free port). ``profiler``: ``scitdog bench``'s
    per-tick instrumentation (simulation).

    The pieces: :func:`build_run` (config, controller, recorder, backend from :mod:`.assembly`)
    and :func:`start_run` (start state, log opened, the experiment type's hooks), shared with
    the batched engine (:mod:`.batch`); :func:`tick_loop` runs them.
    """
    run = resolve(project, exp_name, controller, overrides, ci=ci, seed=seed, wire_comp=wire_comp,
                  backend_opts=backend_opts)
    return run_resolved(run, out_dir=out_dir, out_path=out_path, progress=progress, log_inner=log_inner,
                        log_enabled=log_enabled, code_version=code_version, live_port=live_port, profiler=profiler)


def run_resolved(run: ResolvedRun, *, out_dir: Path | None = None, out_path: Path | None = None,
                 progress: bool = True, log_inner: bool | None = None, log_enabled: bool = True,
                 code_version: str | None = None, live_port: int | None = None, profiler=None) -> RunResult:
    """Run the resolved run ``run`` (:func:`~.resolve.resolve`; the planner's
    :class:`~scitdog_cli.studies.plan.RunRequest` carries one); the options as
    :func:`run_experiment`'s."""
    s = build_run(run, out_dir=out_dir, out_path=out_path, log_inner=log_inner, log_enabled=log_enabled,
                  live_port=live_port, profiler=profiler, progress=progress)
    rec, backend, n_ticks = s.rec, s.backend, s.n_ticks
    t_wall0 = time.perf_counter()
    n_done = 0
    # every way out (SIGTERM/SIGHUP/SIGQUIT, a thread's exception, on hardware the parent or the
    # terminal gone) is an exception here, so the finally stops the motors and finishes the log
    with RunGuard("the log was finished", watch_parent=s.use_can) as guard:
        try:
            start_run(s, code_version)
            bar = _Progress(progress, f"{run.exp.name}/{run.cname}", n_ticks)
            n_done = tick_loop(backend, s.world, s.ctrl, s.hooks, rec, s.obs, n_ticks, bar, poll=guard.poll)
            bar.close()
            rec.finish(n_done, n_ticks)
        except (Exception, KeyboardInterrupt) as e:
            record_failure(rec, e)
            raise
        finally:
            with guard.holding():
                close_run(s)
    wall = time.perf_counter() - t_wall0
    if not log_enabled:
        return run_result(s, n_done, wall, events=False)
    metrics, crit, run = metrics_from_log(s.path)
    return run_result(s, n_done, wall, metrics, crit, view=log_view(run))


def tick_loop(backend, world, ctrl, hooks, rec, obs, n_ticks: int, bar, poll=None) -> int:
    """The run engine: :func:`engine_tick` for ``n_ticks`` ticks; returns the ticks run (the
    hooks may end the run early). ``poll()`` (the :class:`RunGuard`'s) runs before every tick
    (before every compiled segment, :class:`Ticker`) and raises what ended the run from
    elsewhere (a thread's exception, the parent gone)."""
    prof = getattr(backend, "profiler", None)          # scitdog bench instrumentation
    tk = Ticker(backend, world, ctrl, hooks, rec, obs, n_ticks, prof)
    k, shown = 0, -1
    while k < n_ticks:
        if poll is not None:
            poll()
        k, over = tk.advance(k)
        if (k - 1) // 100 > shown:
            shown = (k - 1) // 100
            bar.update(k - 1)
        if over:
            return k
    return n_ticks


class Ticker:
    """One run's ticks, from any tick on: through compiled segments
    (:class:`~scitdog_cli.engine.segment.Segment`) when the run has them (``segments``), else
    one :func:`engine_tick` at a time. The same ticks either way (bit-identical)."""

    #: run ticks in compiled segments where a run's parts allow (False: always tick by tick)
    segments = True

    def __init__(self, backend, world, ctrl, hooks, rec, obs, n_ticks: int, prof=None):
        self.backend, self.world, self.ctrl, self.hooks, self.rec, self.obs = backend, world, ctrl, hooks, rec, obs
        self.n_ticks, self.prof = int(n_ticks), prof
        self.dt = backend.dt_outer_s
        self.record = rec.ch is not None
        self.w_prev = time.perf_counter_ns()
        self.seg = (Segment.build(backend, world, ctrl, hooks, rec, obs, n_ticks)
                    if (self.segments and prof is None) else None)

    def tick(self, k: int) -> None:
        """Tick ``k`` in Python (:func:`engine_tick`)."""
        self.obs, self.w_prev = engine_tick(k, k * self.dt, self.obs, self.backend, self.world, self.ctrl, self.hooks,
                                            self.rec, self.record, self.w_prev, self.prof)

    def advance(self, k: int) -> tuple[int, bool]:
        """Run from tick ``k``: one compiled segment and the tick in Python it stopped for, or
        one tick. Returns the next tick and whether the run is over (the hooks' ``done`` or
        the last tick run)."""
        seg = self.seg
        if seg is None:
            self.tick(k)
            k += 1
            return k, self.hooks.done or k >= self.n_ticks
        code = seg.run(k, self.dt)
        k = int(seg.I[I_K])
        if code == SEG_LIMIT:
            return k, False
        if code == SEG_END:
            return k, True
        if code == SEG_EVENTS:
            self.hooks.report_after((k - 1) * self.dt, int(seg.I[I_ARG]))
            return k, self.hooks.done or k >= self.n_ticks
        if code == SEG_SETTLE:          # the detector has this tick already: its result goes to before()
            t = k * self.dt
            w0 = time.perf_counter_ns()
            self.hooks.before(t, self.obs, settle_ok=bool(seg.I[I_ARG]))
            self.obs, self.w_prev = tick_rest(k, t, self.obs, self.backend, self.world, self.ctrl, self.hooks,
                                              self.rec, self.record, w0, self.w_prev, self.prof)
        elif code == SEG_CTRL_ERROR:
            self.ctrl.raise_fused_error(int(seg.I[I_ARG]))
        elif code == SEG_DIVERGED:
            self.backend.check_divergence()
            raise SimulationDiverged(f"simulation diverged at t = {k * self.dt:.4f} s")   # pragma: no cover
        elif code == SEG_BEFORE:        # the hooks need Python for this tick
            self.tick(k)
        else:                                                           # pragma: no cover
            raise RuntimeError(f"compiled segment: unknown stop code {code}")
        k += 1
        return k, self.hooks.done or k >= self.n_ticks


def engine_tick(k: int, t: float, obs, backend, world, ctrl, hooks, rec, record: bool, w_prev_ns: int,
                prof=None):
    """One tick of every run (single runs and :mod:`.batch`'s robots): ``hooks.before ->
    controller.step -> backend.apply_action -> hooks.after -> recorder``. Returns the new
    observation and this tick's start (``perf_counter_ns``, for the next tick's period).

    ``/truth`` row k is the state at t_k, the instant the observation of tick k describes: it is
    read before the step (the backend's truth arrays hold it until the next ``truth()``).
    """
    w0 = time.perf_counter_ns()
    if prof is not None:
        prof.tick = k
    hooks.before(t, obs)
    return tick_rest(k, t, obs, backend, world, ctrl, hooks, rec, record, w0, w_prev_ns, prof)


def tick_rest(k: int, t: float, obs, backend, world, ctrl, hooks, rec, record: bool, w0: int, w_prev_ns: int,
              prof=None):
    """:func:`engine_tick` after ``hooks.before`` (``w0``: the tick's start)."""
    pc = time.perf_counter_ns
    action = ctrl.step(obs, t)
    w1 = pc()
    truth = world.truth() if (record and world is not None) else None
    applied = backend.apply_action(action)
    w2 = pc()
    ctrl.record_applied(applied)
    obs = backend.get_latest_observation()
    hooks.after(t, obs)
    w3 = pc() if prof is not None else 0
    rec.tick(k, t, ctrl, world, truth)
    if prof is not None:
        prof.record_tick(k, w0, w1, w2, w3, pc())
    rec.timing(k, w1 - w0, w2 - w1, pc() - w2, w0 - w_prev_ns)
    return obs, w0


# ------------------------------------------------------------------------------- metrics
def log_view(run) -> LogView:
    cfg = run.metadata.get("scitdog.config", {})
    exp = json.loads(cfg.get("experiment", "{}"))
    ctrl = json.loads(cfg.get("controller", "null"))
    robot = json.loads(cfg.get("robot", "{}"))
    channels = {topic: dict(c.fields) for topic, c in run.channels.items()}
    protocol = {}
    for k, v in run.metadata.get("scitdog.protocol", {}).items():
        try:
            protocol[k] = float(v)
        except ValueError:
            pass
    t0 = getattr(run, "t0_epoch_ns", 0)
    events = [{"t_s": (e["log_time_ns"] - t0) * 1e-9, "level": e.get("level_name", ""), "message": e.get("message", ""),
               "name": e.get("name", "")} for e in getattr(run, "events", [])]
    meta = run.metadata.get("scitdog.run", {})
    fin = run.metadata.get("scitdog.end", {})

    def num(x):
        try:
            return float(x)
        except (TypeError, ValueError):
            return None

    end = {"finished": bool(fin) and not getattr(run, "salvaged", False), "salvaged": bool(getattr(run, "salvaged", False)),
           "t_end_s": num(fin.get("t_end_s")), "planned_s": num(meta.get("duration_s"))}
    return LogView(channels, exp, ctrl, robot, protocol=protocol, events=events, end=end)


def metrics_of_run(run):
    """Metrics and criteria of a read log (``RunLog``), by the experiment type in its metadata;
    a CAN run held to its deadlines adds the ``timing`` criterion (:func:`timing_criterion`)."""
    metrics, crit = metrics_of_view(log_view(run), run.path)
    tc = timing_criterion(run.metadata.get("scitdog.can_stats", {}))
    if tc is not None:
        metrics["timing_late_fraction"] = tc["value"]
        crit["timing"] = tc
    return metrics, crit


def timing_criterion(can_stats: dict) -> dict | None:
    """A CAN run whose loop was held to its deadlines (real buses, boards in a thread) passes
    only if at most ``timing.late_budget_fraction`` of its cycles were late; None when no
    deadline applied (lock-step simulated boards, an unpaced loop) or the log has no timing."""
    try:
        ok = json.loads(can_stats["timing_ok"])
        frac = float(json.loads(can_stats["late_fraction"]))
        budget = float(json.loads(can_stats["late_budget_fraction"]))
        worst = int(json.loads(can_stats.get("max_consecutive_late", "0")))
    except (KeyError, ValueError, TypeError):
        return None
    if ok is None:
        return None
    return {"value": frac, "min": 0.0, "max": budget, "pass": bool(ok),
            "claim": f"the 1 kHz loop met its deadline budget: {100 * frac:.2f} % of its cycles late "
                     f"(budget {100 * budget:g} %, at most {worst} in a row)"}


def metrics_of_view(view: LogView, where="log"):
    """Metrics and criteria of a run's signals (a read log's :func:`log_view`, or the batched
    engine's in-memory :meth:`.recorder.MemoryRecorder.view`)."""
    try:
        etype = experiment_type(view.experiment.get("type", ""))
    except KeyError:
        raise ScitdogError(f"{where}: not a scitdog experiment log (no known experiment type in metadata)") from None
    metrics = etype.metrics(view)
    metrics.update(contact_estimate_metrics(view))
    return metrics, evaluate_criteria(view.experiment.get("criteria", {}), metrics)


def contact_estimate_metrics(view) -> dict[str, float]:
    """How the controller's contact estimate (``/outer contact``) detected the true contact
    (``/truth contact``), for every run that has both (simulation): touchdown detection delay
    (mean, max), false and missed touchdowns
    (:func:`scitdog_cli.control.contact.contact_detection_stats`). Empty on hardware logs."""
    o, t = view.channels.get("/outer", {}), view.channels.get("/truth", {})
    if "contact" not in o or "contact" not in t or len(o["contact"]) != len(t.get("contact", ())) \
            or not len(o["contact"]):
        return {}
    s = contact_detection_stats(o["t_s"].ravel(), o["contact"] > 0.5, t["contact"] > 0.5)
    return {"contact_touchdown_delay_mean_s": float(s["touchdown_delay_mean_s"]),
            "contact_touchdown_delay_max_s": float(s["touchdown_delay_max_s"]),
            "contact_false_touchdowns": float(s["false_touchdowns"]),
            "contact_missed_touchdowns": float(s["missed_touchdowns"])}


def metrics_from_log(path: Path):
    """Read a finished (or salvaged) scitdog MCAP and recompute its metrics and criteria."""
    run = read_run(path)
    metrics, crit = metrics_of_run(run)
    return metrics, crit, run


class _Progress:
    def __init__(self, enabled: bool, label: str, total: int):
        self.p = None
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.p = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                              TimeRemainingColumn(), transient=True)
            self.p.start()
            self.task = self.p.add_task(label, total=total)
        elif enabled:
            self.label, self.total, self.last = label, total, -1

    def update(self, k):
        if self.p is not None:
            self.p.update(self.task, completed=k)

    def close(self):
        if self.p is not None:
            self.p.stop()
