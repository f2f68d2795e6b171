"""What every experiment type shares: the log view metrics read, trajectories, criteria, and
the :class:`ExperimentType` interface the runner calls instead of branching on a type's name.

An experiment *type* is code (one module in this package, registered by name in
:mod:`scitdog_cli.registry`); an *experiment* is data (``experiments/*.yaml``, ``type: NAME``).
A type owns: the schema of its ``inputs:``, cross-field checks, the simulated scene, the
controller built from trajectory and task force, per-tick hooks on the plant, the metrics
computed from a finished log, the conditions a comparison expands (peaks, heights, variants),
the figures and the table layout.
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from .. import N_LEGS
from ..analysis.impact import roll_pitch
from ..analysis.plots import fig_signals, signal_series
from ..control import cpg
from ..control.leg_controller import LegController
from ..model.kinematics import LegGeometry, foot_position

STANDARD_GRAVITY_MPS2 = 9.81


@dataclass
class LogView:
    """Logged signals by channel and field (numpy arrays), plus the run's resolved config."""

    channels: dict[str, dict[str, np.ndarray]]
    experiment: dict
    controller: dict | None
    robot: dict
    params: dict = field(default_factory=dict)
    #: the run's ``scitdog.protocol`` metadata (e.g. the settled push start), numbers as floats
    protocol: dict = field(default_factory=dict)
    #: the run's ``/events``: ``{"t_s", "level", "message", "name"}`` each, in time order
    events: list = field(default_factory=list)
    #: how the run ended: ``{"finished": bool, "t_end_s": float | None, "planned_s": float | None,
    #: "salvaged": bool}`` (empty: unknown, e.g. a hand-built view)
    end: dict = field(default_factory=dict)

    def ch(self, topic: str) -> dict[str, np.ndarray]:
        return self.channels[topic]


@dataclass(frozen=True)
class Requirement:
    """One thing that must have happened in a run for its metrics to mean what they say (an
    experiment type's :attr:`ExperimentType.requirements`; the runner checks them on every
    finished run, :mod:`scitdog_cli.engine.verdict`).

    It holds when every given test holds: ``event``, an ``/events`` message starting with this
    text (or with one of these texts); ``protocol``, a key of the run's ``scitdog.protocol``
    metadata; ``metric``, a metric that is finite and greater than ``above`` (0: a 0/1 flag such
    as ``flight``, a time, a count). ``missing`` is what the console says when it does not hold
    ("no push"), ``what`` what should have happened; ``voids`` the metrics that then mean nothing
    (shown as "n/a", null in ``--json``).
    """

    missing: str
    what: str
    event: str | tuple[str, ...] = ""
    protocol: str = ""
    metric: str = ""
    above: float = 0.0
    voids: tuple[str, ...] = ()

    def met(self, view: LogView, metrics: dict) -> bool:
        if self.event:
            starts = (self.event,) if isinstance(self.event, str) else tuple(self.event)
            if not any(str(e.get("message", "")).startswith(starts) for e in view.events):
                return False
        if self.protocol and self.protocol not in view.protocol:
            return False
        if self.metric:
            v = metrics.get(self.metric)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= self.above:
                return False
        return True


@dataclass(frozen=True)
class Condition:
    """One condition of a comparison beside the controller: overrides of the experiment and the
    wire-compensation variant (None: the controller's own setting)."""

    overrides: tuple = ()
    wire_comp: bool | None = None


class Hooks:
    """Per-tick actions of an experiment on the plant (nothing by default).

    ``before(t, obs)`` runs before the controller's step of tick ``t``, ``after(t, obs)`` after
    the backend applied it (``obs`` = the new observation). ``done`` ends the run early;
    ``protocol`` (name -> number) is written to the log's ``scitdog.protocol`` metadata.
    """

    done = False

    def __init__(self) -> None:
        self.protocol: dict[str, float] = {}

    def before(self, t: float, obs) -> None:
        pass

    def after(self, t: float, obs) -> None:
        pass

    def compiled(self) -> CompiledHooks | None:
        """What a compiled run segment (:mod:`scitdog_cli.engine.segment`) needs to run these
        hooks without Python from this tick on, or None (the ticks then run in Python). Hooks
        that do nothing per tick: :data:`HOOKS_NONE`."""
        if type(self).before is Hooks.before and type(self).after is Hooks.after:
            return CompiledHooks(HOOKS_NONE)
        return None


#: kinds of :class:`CompiledHooks`: nothing per tick; the impact protocol
#: (:mod:`scitdog_cli.experiments.protocol`: the settle test, the push's events, the landing)
HOOKS_NONE, HOOKS_IMPACT = 0, 1


@dataclass(frozen=True)
class CompiledHooks:
    """A protocol's per-tick state for the compiled run segment: its kind and its arrays (the
    protocol's ``H`` and, for a settle test, :class:`~scitdog_cli.analysis.settle.SettleDetector`'s
    state and rings), all written in place."""

    kind: int
    H: np.ndarray = field(default_factory=lambda: np.zeros(1))
    settle_state: np.ndarray = field(default_factory=lambda: np.zeros(1))
    com_ring: np.ndarray = field(default_factory=lambda: np.zeros((1, 3)))
    wmax_ring: np.ndarray = field(default_factory=lambda: np.zeros(1))


class ExperimentType:
    """Defaults for a type; a type module subclasses it and registers an instance."""

    #: the ``type:`` an experiment file gives
    name = ""
    #: the schema of the file's ``inputs:`` (a ``config.spec.Obj``)
    inputs: Any = None
    #: False: the run has no leg controller (the firmware is driven directly)
    needs_controller = True

    def compiled_ticks(self, exp) -> bool:
        """Whether a simulated run of ``exp`` ticks in compiled segments
        (:mod:`scitdog_cli.engine.segment`: its trajectory, task force and hooks have compiled
        forms); a test builds every type's runs and checks the claim. Default: no."""
        return False
    #: True: the run needs the simulated world (e.g. a press plate): not on bare hardware
    needs_world = False
    #: metrics the run tables show, in order
    key_metrics: tuple[str, ...] = ()
    #: whether a comparison over seeds summarises this type as a study (intervals, paired)
    study = False
    #: a study keeps every seed's figure series (its figures draw bands over the seeds), not one
    series_over_seeds = False
    #: the study tables of a comparison over seeds: (metric, title, scale, unit), the first three
    #: also in the paired table; () = the first metrics
    study_table: tuple = ()
    #: a landing type: a study cell of runs without a flight phase reads "no flight"
    landing = False
    #: the override key of the type's tunable push (impact: the peak force, ``inputs.peak_N``),
    #: which ``--peak`` sets and a matched comparison (``--match-touchdown-speed``) tunes per
    #: controller; None: the type has no push
    push_key: str | None = None
    #: the feet make and break ground contact (landings, gaits): the contact estimate's
    #: detection delays against the true contact are worth reporting (``scitdog ablation``)
    ground_contacts = False
    #: what "the experiment happened" means beyond running its planned time (a push, a flight):
    #: checked on every finished run; a run that misses one reports it instead of "pass"
    requirements: tuple[Requirement, ...] = ()
    #: plan order: every controller at one condition, then the next (False: per controller,
    #: its conditions together, e.g. a spring with and without wire compensation)
    conditions_first = True
    #: the channels :meth:`metrics` reads: a run whose signals stay in memory (the batched
    #: engine) keeps only these (the 5 kHz ``/inner`` is the largest: leave it out only if no
    #: metric of the type reads it)
    metrics_channels: tuple[str, ...] = ("/outer", "/truth", "/inner")

    # ------------------------------------------------------------------ configuration
    def check(self, exp, file: str) -> None:
        """Cross-field checks of a validated experiment (raise ConfigError)."""

    def setup(self, exp, robot, seed: int | None = None) -> dict:
        """Keyword arguments of the simulated scene (``SimSetup``) beyond the file's ``setup:``
        (``seed``: the run's seed, e.g. for a random ground)."""
        return {}

    def params(self, exp: dict, wire_comp: bool | None = None) -> dict:
        """What names a run beside its controller (file names, table labels); ``exp`` is the
        plain-dict experiment (as logged)."""
        return {} if wire_comp is None else {"wc": int(bool(wire_comp))}

    def conditions(self, exp, overrides=(), *, compare: bool = False, given: list | None = None) -> list[Condition]:
        """The conditions to run: ``given`` (a list of values of the type's main input, e.g. push
        peaks from ``--peak``), else the type's comparison defaults when ``compare``, else the
        file as it is."""
        if given:
            raise ValueError(f"{self.name} takes no condition values")
        return [Condition()]

    # -------------------------------------------------------------------- running
    def task_force(self, exp, robot):
        """An optional foot-force task for the controller's feed-forward (``f(t, contact, R)``)."""
        return None

    def controller(self, robot, exp, spec):
        """The outer-loop controller of a run (``spec`` = resolved controller, or None)."""
        t0 = float(getattr(exp.inputs, "settle_s", 0.0))
        traj = make_trajectory(robot, exp.trajectory, t0_s=t0)
        return LegController(robot, spec, traj, task_force=self.task_force(exp, robot))

    def hooks(self, exp, world, robot, *, ctrl, event: Callable[[float, str, str], None], dt_s: float,
              label: str = "") -> Hooks:
        """The per-tick hooks of a run; ``world`` is the simulated world (None on hardware)."""
        return Hooks()

    def duration_note(self, exp, duration_s: float) -> str:
        """A warning for the log when ``duration_s`` leaves this type's protocol too little time
        ("" = none)."""
        return ""

    # ------------------------------------------------------------------- analysis
    def metrics(self, log: LogView) -> dict[str, float]:
        raise NotImplementedError

    def series(self, view: LogView, metrics: dict, label: str, controller: str) -> dict[str, Any]:
        """The few arrays this type's figures need (small: a comparison keeps one per run)."""
        return {"type": self.name, "label": label or controller, "controller": controller,
                "metrics": dict(metrics), **signal_series(view.channels)}

    def figures(self, rows: list[dict], fig_dir: Path, prefix: str) -> list[Path]:
        """The comparison figures of rows of this type (rows with ``_series``)."""
        return []

    def log_figures(self, s: dict, out: Path, stem: str, label: str) -> list[Path]:
        """``scitdog replay --plot``: this type's figure of one run (plus the key signals)."""
        return [fig_signals(s, out / f"{stem}_signals.png", title=label)] if "e_r" in s else []

    def print_table(self, result: dict, console) -> None:
        """An optional side-by-side table of a comparison (before the per-run table)."""

    def explain(self, criterion: str, result: dict, metrics: dict) -> str:
        """What a failed criterion means physically, in one sentence ("" = nothing beyond the
        threshold and the measured value); ``result`` is the criterion's evaluation
        (:func:`evaluate_criteria`). The runner prints it under the FAIL line."""
        return ""


# --------------------------------------------------------------------------- trajectories
class Delayed:
    """Hold ``traj``'s start position until ``t0_s``, then play it from its own t = 0."""

    def __init__(self, traj, t0_s: float):
        self.traj, self.t0 = traj, t0_s

    def evaluate(self, t_s, pos, vel, acc):
        if t_s < self.t0:
            self.traj.evaluate(0.0, pos, vel, acc)
            vel.fill(0.0)
            acc.fill(0.0)
        else:
            self.traj.evaluate(t_s - self.t0, pos, vel, acc)


def nominal_feet(robot) -> np.ndarray:
    geom = LegGeometry.from_robot(robot)
    q = np.tile(np.asarray(robot.leg.stand_q_rad, float), (N_LEGS, 1))
    return foot_position(q, geom)


def make_trajectory(robot, traj_cfg, t0_s: float = 0.0):
    nom = nominal_feet(robot)
    t = traj_cfg.type
    if t == "hold":
        return cpg.Hold(nom)
    if t == "radial_sine":
        geom = LegGeometry.from_robot(robot)
        legs = np.zeros(N_LEGS, dtype=bool)
        legs[list(traj_cfg.legs)] = True
        return Delayed(cpg.RadialSine(traj_cfg.amplitude_m, traj_cfg.freq_hz, nom, geom, legs), t0_s)
    if t == "cpg":
        return Delayed(cpg.CPG(traj_cfg.step_length_m, traj_cfg.step_height_m, traj_cfg.period_s,
                               traj_cfg.duty_factor, traj_cfg.gait, nom), t0_s)
    raise ValueError(t)


# ------------------------------------------------------------------------------ criteria
def evaluate_criteria(criteria: dict, metrics: dict) -> dict[str, dict]:
    """Pass/fail of each criterion in the experiment file (missing or NaN metric = fail).

    A rule with ``requires: M`` applies only when metric ``M`` is 1 (e.g. a landing rule and
    ``flight``); otherwise it is reported with ``"applies": False`` and passes.
    """
    out = {}
    for name, rule in criteria.items():
        v = metrics.get(name)
        lo, hi = float(rule["min"]), float(rule["max"])
        req = rule.get("requires") or ""
        applies = not req or metrics.get(req) == 1.0
        ok = (not applies) or (v is not None and isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi)
        out[name] = {"value": v, "min": lo, "max": hi, "pass": bool(ok), "claim": rule.get("claim", "")}
        if req:
            out[name]["applies"] = bool(applies)
    return out


def after(t: np.ndarray, t0: float) -> np.ndarray:
    return t >= t0 - 1e-12


def roll_pitch_yaw(quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch (:func:`scitdog_cli.analysis.impact.roll_pitch`) and yaw of unit quaternions."""
    q = np.asarray(quat_wxyz, float).reshape(-1, 4)
    w, x, y, z = q.T
    roll, pitch = roll_pitch(q)
    return roll, pitch, np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def stance_body_forces(w_world: np.ndarray, R: np.ndarray | None, contact: np.ndarray, body: np.ndarray,
                       out: np.ndarray) -> np.ndarray:
    """A task force's last step: the per-leg world-frame foot forces ``w_world`` (4, 3) in the
    body frame (each row ``R.T @ w_i``, into the scratch ``body``; ``R`` None = level trunk)
    copied into ``out`` for the legs in ``contact`` only (the other rows of ``out`` are left
    as they are: the callers zero them first). No allocation."""
    if R is not None:
        np.dot(w_world, R, out=body)
        w_world = body
    np.copyto(out, w_world, where=contact[:, None])
    return out


def gravity_mps2(robot) -> float:
    """Magnitude of gravity from the robot config (``sim.gravity_mps2``)."""
    return float(robot.sim.gravity_mps2)


def log_gravity_mps2(robot: dict) -> float:
    """Gravity of a logged robot config (a plain dict); 9.81 for logs older than the key."""
    return float(robot.get("sim", {}).get("gravity_mps2", STANDARD_GRAVITY_MPS2))


def plain_ns(d):
    """A plain config dict (as stored in a log) with attribute access, for the model's ``from_robot``."""
    return json.loads(json.dumps(d), object_hook=lambda x: SimpleNamespace(**x))
