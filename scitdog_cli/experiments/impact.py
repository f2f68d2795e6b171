"""Impact mitigation (paper Sec. 4.C, Figs. 9-11): the jump-and-land experiment and the drop.

``impact``: the robot stands until it has settled to its own equilibrium, then pushes itself up
through the feed-forward path (each leg its fixed share of a force profile while its own foot is
down), flies and lands. ``drop``: the robot starts above its standing height and falls onto four
feet, the same landing for every controller. Both are measured by :func:`metrics_impact`.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import LEGS, N_LEGS
from ..analysis import plots
from ..analysis.impact import (
    SettleDetector,
    band_excursions,
    find_landing,
    first_trough_after,
    kinematic_height,
    max_in_interval,
    peak_in_interval,
    per_leg_aligned,
    rms_about,
    roll_pitch,
    settling_time,
    touchdown_speed,
    window_mask,
)
from ..analysis.plots import fig_impact
from ..analysis.tables import fmt, gain_text
from ..backends.sim.mjcf import standing_height_m
from ..config.spec import POS, Bool, List, Num, Obj, Str
from ..errors import ConfigError, ScitdogError
from ..model.motor_leg import MotorLegParams, load_torque
from ..registry import register
from . import protocol as P
from .base import (
    HOOKS_IMPACT,
    HOOKS_NONE,
    CompiledHooks,
    Condition,
    ExperimentType,
    Hooks,
    LogView,
    Requirement,
    gravity_mps2,
    log_gravity_mps2,
    plain_ns,
)

_EYE3 = np.eye(3)     # a level trunk (no attitude given)


def push_window(log: LogView) -> tuple[float, float]:
    """(start, end) of the push in log time, s; a drop has none (its fall starts at t = 0).

    The push starts when the robot has settled (the impact protocol's settle detector); the
    run records that time in its ``scitdog.protocol`` metadata (``t_push_start_s``). A log
    without it (older or salvaged) falls back to ``inputs.settle_s``, the earliest start.
    """
    inp = log.experiment["inputs"]
    if "drop_height_m" in inp:
        return 0.0, 0.0
    t0 = log.protocol.get("t_push_start_s")
    t0 = float(t0) if t0 is not None else float(inp["settle_s"])
    return t0, t0 + float(inp["push_duration_s"])


def impact_signals(log: LogView) -> dict:
    """The signals the impact metrics read, from the simulator's truth when the log has it, else
    from what the robot measures (a hardware log):

    ============  ==========================================  ======================================
    signal        simulation (``/truth``)                     hardware (``/outer``)
    ============  ==========================================  ======================================
    contact       true foot contact                           the controller's contact estimate
    knee load     |wire torque|                               |paper eq. (6) load torque| of the knee
                                                              motor: measured torque - motor
                                                              friction - J_m x d(omega_m)/dt
    COM height    true COM z                                  kinematic height (encoders + IMU)
    attitude      true trunk quaternion                       IMU quaternion
    ============  ==========================================  ======================================

    ``measured`` is True for the hardware form.
    """
    outer = log.ch("/outer")
    to = outer["t_s"].ravel()
    h_kin = kinematic_height(outer["x"], outer["imu_quat"], outer["contact"] > 0.5)
    tr = log.channels.get("/truth")
    if tr and len(tr.get("t_s", ())):
        return {"measured": False, "t": tr["t_s"].ravel(), "contact": tr["contact"] > 0.5,
                "knee": np.abs(tr["tau_wire"]), "com_z": tr["com"][:, 2], "quat": tr["trunk_quat_wxyz"],
                "grf_z": tr["grf"][:, 2::3].sum(axis=1), "t_outer": to, "h_kin": h_kin}
    if "tau_measured" not in outer:
        raise KeyError("/outer has no tau_measured (a log older than the measured-signal metrics) and no /truth")

    p = MotorLegParams.from_robot(plain_ns(log.robot))
    w = outer["dq_motor"]
    dw = np.gradient(w, to, axis=0) if to.size > 1 else np.zeros_like(w)
    tau_l = load_torque(outer["tau_measured"], w, dw, p)[:, 2::3]     # the knees' columns
    return {"measured": True, "t": to, "contact": outer["contact"] > 0.5, "knee": np.abs(tau_l), "com_z": None,
            "quat": outer["imu_quat"], "grf_z": None, "t_outer": to, "h_kin": h_kin}


def impact_window(log: LogView, sig: dict | None = None) -> tuple[float, float, dict]:
    """Impact start: first time after take-off when all four feet touch again (paper Sec. 4.C).

    Returns ``(t_all_down, t_push_end, info)``; ``info`` holds the :class:`Landing` fields. A run
    whose feet never all left the ground has ``info["flight"] = False`` and ``t_all_down`` NaN.
    """
    sig = sig or impact_signals(log)
    t0, t1 = push_window(log)
    land = find_landing(sig["t"], sig["contact"], t0)
    info = {"flight": land.flight, "t_takeoff_s": land.t_takeoff_s, "t_first_touch_s": land.t_first_touch_s,
            "t_touchdown_s": land.t_touchdown_s, "stagger_s": land.stagger_s, "i_first_touch": land.i_first_touch}
    return land.t_all_down_s, t1, info


def _standing_window(t: np.ndarray, t_push0: float, drop: bool, width_s: float) -> np.ndarray:
    """Samples that define the standing equilibrium: the settled stand just before the push,
    or, for a drop (no stand before), the last 0.2 s of the run."""
    if drop:
        return t >= t[-1] - 0.2 + 1e-12
    return (t >= t_push0 - width_s - 1e-12) & (t < t_push0 - 1e-12)


def _mean_over(x: np.ndarray, mask: np.ndarray) -> float:
    m = mask & np.isfinite(x)
    return float(np.mean(x[m])) if m.any() else float("nan")


def metrics_impact(log: LogView) -> dict[str, float]:
    """Impact metrics of one jump (or drop) and landing, from the log (paper Figs. 9-11).

    The paper defines mitigation as "the impact peak of the load should be small, also the change
    of the robot's COM caused by the impact should be small" (Sec. 3); its (a) panels plot the
    average of the four knee loads over time, its (b) panels the vertical COM deviation against
    a reference common to every controller. The headline metrics below measure exactly that; the
    older readings (a time mean of the load, deviations from each controller's own stand) are
    kept under names that say what they are.

    Event definitions are those of :mod:`scitdog_cli.analysis.impact` (take-off, per-leg
    touchdown, first touch, all down). The signals are the simulator's truth, or on a hardware log
    (no ``/truth``) what the robot measures (:func:`impact_signals`; then ``measured_signals`` is
    1 and "true COM" means the kinematic estimate). ``L(t)`` is the four-knee average of the knee
    load (|wire torque|), ``L_s`` its static value in the stand (the settled stand before the
    push; a drop: the last 0.2 s of the run).

    The landing window runs from the first touch ``t1`` until the load and the COM have settled
    (``landing_settle_time_s``), at most ``inputs.landing_window_s`` and the end of the run; every
    peak and dip below lies inside it by definition of settling, so they are taken over the capped
    window ``[t1, t1 + landing_window_s)``.

    Landing
      ``flight``: 1 if all four feet left the ground after the push start, else 0 (then the
      landing metrics are NaN: the run is "no flight", not a landing).
      ``t_takeoff_s``, ``t_first_touch_s``, ``t_impact_s`` (all down), ``touchdown_stagger_s``
      (latest minus earliest touchdown), ``landing_roll_rad`` / ``landing_pitch_rad`` (trunk
      attitude at the first touch: reported, not bounded: the knee rotors' momentum in flight
      tilts the robot), ``flight_time_s``, ``jump_height_m`` (highest COM after the push start
      minus the standing height; hardware: the kinematic height at lift-off above the stand plus
      the ballistic rise ``g T^2 / 8`` of the flight time T).
      ``touchdown_speed_mps``: the downward vertical COM speed at the first touch (every landing
      metric depends on it; :func:`~scitdog_cli.analysis.impact.touchdown_speed`, exact for the
      ballistic flight; hardware: ``g T / 2 + (h_off - h_touch) / T`` from the flight time T and
      the kinematic heights at lift-off and at the touch, NaN for a drop);
      ``com_height_at_touch_m``: the COM height at that sample.
    Knee load, the paper's (a) curve
      ``knee_load_static_Nm``: ``L_s``. ``knee_load_avg_peak_Nm``: the largest ``L`` in the
      landing window; ``knee_load_avg_peak_ratio``: that over ``L_s``.
      ``knee_load_avg_peak_compliant_Nm``: the largest ``L`` after the first, inertial spike (from
      the trough that ends it, the first local minimum of ``L`` after the peak): the peak of the
      phase the compliance law shapes. ``knee_load_fluct_rms_Nm``: RMS of ``L - L_s`` from that time to the
      window's end (the load "falls back and fluctuates, and eventually stabilizes at the gravity
      load"); ``knee_load_osc_count``: oscillations above ``L_s (1 + b)`` in that interval
      (:func:`~scitdog_cli.analysis.impact.band_excursions`, ``b`` = ``inputs.knee_settle_band_rel``);
      ``knee_load_settle_time_s``: from ``t1`` to the last time ``L`` is outside ``L_s (1 +- b)``.
    Knee load, other readings
      ``knee_load_peak_<leg>_Nm`` / ``knee_load_time_mean_<leg>_Nm``: peak / time mean of that
      knee's load over ``[its own touchdown, + w)``, ``w`` = ``inputs.impact_window_s``;
      ``knee_load_peak_Nm``: the largest single knee's peak; ``knee_load_time_mean_Nm``: the mean of
      the four means (a time mean over a fixed window is momentum bookkeeping: impulse =
      ``m dv + m g w``, set by the touchdown speed; never the headline);
      ``knee_load_peak_all4_Nm`` / ``knee_load_time_mean_all4_Nm``: the window ``[all down, + w)``.
    Wire, by phase (push: push start to take-off; flight: take-off to first touch; landing: first
    touch to the end of the run)
      ``wire_torque_max_Nm`` (the whole run), ``wire_torque_max_push_Nm``,
      ``wire_torque_max_flight_Nm``, ``wire_torque_max_landing_Nm``; ``wire_intact_<phase>``: 1 if
      that phase's maximum stays below ``robot.wire.strength_Nm`` (the wire is the designed weak
      link), ``wire_intact``: all phases; ``knee_endstop_flight``: 1 if a knee reached its joint
      limit (within 0.01 rad, ``/truth q_load``) in flight: a wire peak in flight is then an
      end-stop strike of the extending leg, not a landing load (NaN on hardware).
    COM, the paper's (b) curve (the kinematic estimate of the trunk height above the stance feet,
    encoders and IMU, as the paper estimates the COM; its reference is common to every controller)
      ``com_ref_height_m``: the height the commanded foot positions ``x_des`` give (the same stand
      command for every controller); ``com_static_sag_m``: that minus the estimated stand
      (gravity's steady-state error: "a higher stiffness reduces the steady-state error");
      ``com_drop_from_ref_max_m``: the largest ``h_ref - h_kin`` in the landing window (sag plus
      dynamic dip).
    COM, the dynamic part (true COM; hardware: the kinematic estimate)
      ``standing_com_height_m``: the stand; ``com_dip_below_stand_m``: the largest drop below it in
      the landing window (0 if it never goes below); ``com_settle_time_s``: from ``t1`` to the last
      time the COM is outside its final value +- ``inputs.com_settle_band_m``;
      ``com_steady_offset_m``: final (last 0.2 s) minus the stand; ``landing_settle_time_s``: the
      larger of the two settle times (the window's settled end, capped).
    Posture and gains: ``upright``, ``roll_max_rad``, ``pitch_max_rad`` (after the push start);
    K_vs / K_d range over the landing window and the total vertical GRF peak in it (simulation only).
    """
    outer = log.ch("/outer")
    sig = impact_signals(log)
    t = sig["t"]
    inp = log.experiment["inputs"]
    drop = "drop_height_m" in inp
    win = float(inp["impact_window_s"])
    cap = float(inp.get("landing_window_s", 1.0))
    band_rel = float(inp.get("knee_settle_band_rel", 0.1))
    com_band = float(inp.get("com_settle_band_m", 0.005))
    g = log_gravity_mps2(log.robot)
    t_push0, _ = push_window(log)
    t_all, _, info = impact_window(log, sig)
    flight = bool(info["flight"])
    nan = float("nan")
    knee = sig["knee"]                               # (N, 4)
    L = knee.mean(axis=1)                            # the four-knee average, the paper's (a) curve
    to, h_kin = sig["t_outer"], sig["h_kin"]
    stand_w = float(log.protocol.get("settle_window_s", 0.1))
    swo = _standing_window(to, t_push0, drop, stand_w)
    h_stand = _mean_over(h_kin, swo)
    com_z = sig["com_z"] if sig["com_z"] is not None else h_kin
    sw = _standing_window(t, t_push0, drop, stand_w)
    z_stand = _mean_over(com_z, sw)
    if not math.isfinite(z_stand):
        z_stand = float(com_z[0])
    L_s = _mean_over(L, sw)
    roll, pitch = roll_pitch(sig["quat"])
    after = t >= t_push0 - 1e-12
    m: dict[str, float] = {"flight": float(flight), "t_push_start_s": t_push0,
                           "standing_com_height_m": z_stand, "measured_signals": float(sig["measured"])}
    if "settle_time_s" in log.protocol:
        m["stand_settle_time_s"] = float(log.protocol["settle_time_s"])
    if not flight:           # no landing: nothing below is a landing metric
        t_all = nan
    i1 = int(info["i_first_touch"]) if flight else -1
    t1 = float(info["t_first_touch_s"]) if flight else nan
    t_off = float(info["t_takeoff_s"])
    t_fl = t1 - t_off if flight else nan
    if sig["measured"]:      # no COM in flight: lift-off height + the ballistic rise of the flight time
        before: np.ndarray | list[int] = (np.nonzero((to < t_off - 1e-12) & np.isfinite(h_kin))[0]
                                          if flight else [])
        lift = float(h_kin[before[-1]]) - h_stand if len(before) else 0.0
        jump = lift + g * t_fl ** 2 / 8.0 if flight else nan
        # ballistic between the estimated heights at lift-off and at the touch, T apart:
        # v_td = g T / 2 + (h_off - h_touch) / T
        at: np.ndarray | list[int] = np.nonzero((to >= t1 - 1e-12) & np.isfinite(h_kin))[0] if flight else []
        if flight and not drop and len(before) and len(at):
            v_td = g * t_fl / 2.0 + (float(h_kin[before[-1]]) - float(h_kin[at[0]])) / t_fl
        else:
            v_td = nan
    else:
        jump = float(np.max(com_z[after]) - z_stand) if after.any() else nan
        v_td = touchdown_speed(t, com_z, i1, g) if flight else nan
    m.update({
        "t_takeoff_s": t_off, "t_first_touch_s": float(info["t_first_touch_s"]),
        "t_impact_s": t_all, "touchdown_stagger_s": float(info["stagger_s"]) if flight else nan,
        "flight_time_s": t_fl, "touchdown_speed_mps": v_td,
        "com_height_at_touch_m": float(com_z[i1]) if i1 >= 0 else nan,
        "landing_roll_rad": float(roll[i1]) if i1 >= 0 else nan,
        "landing_pitch_rad": float(pitch[i1]) if i1 >= 0 else nan,
        "jump_height_m": jump,
    })
    # ---- the landing window and the settle times that end it
    t_end = min(t1 + cap, float(t[-1]) + 1e-9) if flight else nan
    tail = (t >= t[-1] - 0.2 + 1e-12) & np.isfinite(com_z)
    z_final = float(np.mean(com_z[tail])) if tail.any() else nan
    knee_settle = (settling_time(t, L, t1, band_rel * L_s, L_s, t_end)
                   if flight and math.isfinite(L_s) else nan)
    com_settle = (settling_time(t, np.nan_to_num(com_z, nan=z_final), t1, com_band, z_final, t_end)
                  if flight else nan)
    # ---- knee load: the paper's (a) curve
    peak, t_peak = peak_in_interval(t, L, t1, t_end)
    t_rung = first_trough_after(t, L, t_peak, t_end)            # the trough after the inertial spike
    m["knee_load_static_Nm"] = L_s
    m["knee_load_avg_peak_Nm"] = peak
    m["knee_load_avg_peak_ratio"] = peak / L_s if L_s > 0 else nan
    m["knee_load_avg_peak_compliant_Nm"] = peak_in_interval(t, L, t_rung, t_end)[0]
    m["knee_load_fluct_rms_Nm"] = rms_about(t, L, L_s, t_rung, t_end)
    m["knee_load_osc_count"] = (float(band_excursions(t, L, L_s, band_rel * L_s, t_rung, t_end))
                                if math.isfinite(t_rung) else nan)
    m["knee_load_settle_time_s"] = knee_settle
    # ---- knee load: the other readings
    td = np.asarray(info["t_touchdown_s"], float) if flight else np.full(4, nan)
    peaks, means = per_leg_aligned(t, knee, td, win)
    for i, leg in enumerate(LEGS):
        m[f"knee_load_peak_{leg}_Nm"] = float(peaks[i])
        m[f"knee_load_time_mean_{leg}_Nm"] = float(means[i])
    m["knee_load_peak_Nm"] = float(np.max(peaks)) if np.all(np.isfinite(peaks)) else nan
    m["knee_load_time_mean_Nm"] = float(np.mean(means)) if np.all(np.isfinite(means)) else nan
    w = window_mask(t, t_all, win)
    m["knee_load_peak_all4_Nm"] = float(knee[w].max()) if w.any() else nan
    m["knee_load_time_mean_all4_Nm"] = float(knee[w].mean()) if w.any() else nan
    # ---- wire, by phase
    strength = float(log.robot.get("wire", {}).get("strength_Nm", float("inf")))
    m["wire_torque_max_Nm"] = float(knee.max()) if knee.size else nan
    t_stop = float(t[-1]) + 1.0
    phases = {"push": (t_push0, t_off if flight else t_stop), "flight": (t_off, t1), "landing": (t1, t_stop)}
    for ph, (a, b) in phases.items():
        v = max_in_interval(t, knee, a, b) if (flight or ph == "push") else nan
        m[f"wire_torque_max_{ph}_Nm"] = v
        m[f"wire_intact_{ph}"] = float(not v >= strength)       # NaN (no such phase) is intact
    m["wire_intact"] = float(m["wire_torque_max_Nm"] < strength)
    m["knee_endstop_flight"] = _endstop_in(log, t_off, t1) if flight else nan
    # ---- COM: the paper's (b) curve against the common reference
    x_des = outer.get("x_des")
    if x_des is not None:
        h_ref_t = kinematic_height(x_des, outer["imu_quat"], np.ones((len(to), 4), bool))
        h_ref = _mean_over(h_ref_t, swo)
    else:
        h_ref = nan
    m["com_ref_height_m"] = h_ref
    m["com_static_sag_m"] = h_ref - h_stand
    wo_land = (to >= t1 - 1e-12) & (to < t_end - 1e-12) & np.isfinite(h_kin) if flight else np.zeros(len(to), bool)
    m["com_drop_from_ref_max_m"] = float(np.max(h_ref - h_kin[wo_land])) if wo_land.any() else nan
    # ---- COM: the dynamic part
    wl = (t >= t1 - 1e-12) & (t < t_end - 1e-12) & np.isfinite(com_z) if flight else np.zeros(len(t), bool)
    m["com_dip_below_stand_m"] = float(max(0.0, z_stand - np.min(com_z[wl]))) if wl.any() else nan
    m["com_settle_time_s"] = com_settle
    m["com_steady_offset_m"] = z_final - z_stand
    m["landing_settle_time_s"] = max(knee_settle, com_settle) if flight else nan
    m["standing_height_kin_m"] = h_stand
    # ---- posture, gains, GRF
    m["upright"] = float(bool(np.max(np.abs(roll[after]), initial=0.0) < 0.5
                              and np.max(np.abs(pitch[after]), initial=0.0) < 0.5))
    m["roll_max_rad"] = float(np.max(np.abs(roll[after]), initial=0.0))
    m["pitch_max_rad"] = float(np.max(np.abs(pitch[after]), initial=0.0))
    wo = (to >= t1 - 1e-12) & (to < t_end - 1e-12) if flight else np.zeros(len(to), bool)
    for key, unit in (("k_vs", "Npm"), ("k_d", "Nspm")):
        v = outer[key][wo]
        m[f"{key}_min_{unit}"] = float(v.min()) if v.size else nan
        m[f"{key}_max_{unit}"] = float(v.max()) if v.size else nan
    gz = sig["grf_z"]
    m["grf_peak_N"] = float(np.max(gz[wl])) if (gz is not None and wl.any()) else nan
    return m


def _endstop_in(log: LogView, t0: float, t1: float, tol_rad: float = 0.01) -> float:
    """1 if a knee's true angle came within ``tol_rad`` of its joint limit in ``[t0, t1)``, 0 if
    not, NaN without ``/truth q_load`` (a hardware log) or the limits."""
    tr = log.channels.get("/truth") or {}
    q = tr.get("q_load")
    leg = log.robot.get("leg", {})
    if q is None or "q_min_rad" not in leg or not (math.isfinite(t0) and math.isfinite(t1)):
        return float("nan")
    t = tr["t_s"].ravel()
    sel = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
    if not sel.any():
        return 0.0
    qk = np.asarray(q, float)[sel][:, 2::3]
    lo, hi = float(leg["q_min_rad"][2]), float(leg["q_max_rad"][2])
    return float(bool(np.any(qk <= lo + tol_rad) or np.any(qk >= hi - tol_rad)))


def half_sine(t: float, t0: float, T: float, peak: float, profile: str) -> float:
    if t < t0 or t >= t0 + T:
        return 0.0
    if profile == "rect":
        return peak
    return peak * math.sin(math.pi * (t - t0) / T)


class _PushForce:
    """A task force given by :func:`~scitdog_cli.experiments.protocol.push_force` on the
    subclass's ``TF`` vector (into ``f``): called tick by tick from Python, or its ``TF``
    handed to a compiled run segment (:meth:`compiled`)."""

    TF: np.ndarray
    f: np.ndarray

    def __call__(self, t_s: float, contact: np.ndarray, R: np.ndarray | None = None, *_state) -> np.ndarray:
        P.push_force(self.TF, float(t_s), contact, _EYE3 if R is None else R, self.f)
        return self.f

    def compiled(self) -> np.ndarray:
        """The ``TF`` vector a compiled run segment hands to :func:`~scitdog_cli.experiments.protocol.push_force`."""
        return self.TF


class ImpactPush(_PushForce):
    """The impact experiment's vertical force profile, applied through the feed-forward path
    (paper Sec. 4.C): each leg i pushes the ground with its fixed share ``-s_i F(t)`` (plus the
    same share of ``body_weight_ff`` x the body weight) while its own foot is in contact; a leg
    that leaves the ground stops pushing and nothing is redistributed to the others.

    How ``peak_N`` is read (the paper says only "a vertical impulse of 200, 500 or 800 N peak";
    ``inputs.push_peak_per`` and ``inputs.push_weight_term``):

    * ``push_peak_per: total`` - the four legs together push ``F(t)`` with peak ``peak_N``;
      ``leg`` - each leg pushes a profile of peak ``peak_N`` (``4 F(t)`` in all);
    * ``push_weight_term: true`` - the push also carries the body weight: ``F(t) + W s(t)``
      with ``s`` the profile's shape (0..1), so ``peak_N`` is the push *net of the weight* the
      springs were carrying (as the springs unload while the legs extend, without it the push's
      first ``W`` only takes over the weight).

    Shares (``inputs.push_shares``): ``equal`` gives every leg 1/4; ``static_load`` (default)
    gives each leg the fraction of the weight it carries in the settled stand, so the push's
    resultant passes where the weight's does (through the COM) and pitches nothing: the
    runner measures it at the settle instant from the controller's own virtual-spring forces
    (:meth:`set_shares`). Sharing ``F`` among the legs still in contact instead (``F/n_stance``)
    hands the whole push to the last foot on the ground at lift-off and launches the robot
    tilted.

    The push starts when :meth:`start` is called (the runner calls it once the robot has
    settled); before that the legs only stand.
    """

    def __init__(self, robot, inputs):
        weight = float(robot.body.total_mass_kg) * gravity_mps2(robot)
        peak = float(inputs.peak_N) * (N_LEGS if inputs.push_peak_per == "leg" else 1)
        w_push = weight if bool(inputs.push_weight_term) else 0.0    # added with the profile's shape
        #: the push's parameters and state (:mod:`scitdog_cli.experiments.protocol`'s ``TF``)
        self.TF = np.zeros(P.TF_SIZE)
        self.TF[P.TF_T0], self.TF[P.TF_T], self.TF[P.TF_PEAK] = math.inf, float(inputs.push_duration_s), peak + w_push
        self.TF[P.TF_WBODY] = float(inputs.body_weight_ff) * weight
        self.TF[P.TF_RECT] = float(inputs.profile == "rect")
        self.shares = self.TF[P.TF_SHARE:P.TF_SHARE + N_LEGS]
        self.shares[:] = 1.0 / N_LEGS
        self.f = np.zeros((N_LEGS, 3))

    @property
    def t0(self) -> float:
        return float(self.TF[P.TF_T0])

    @property
    def F_now(self) -> float:
        """The profile's force at the last call (N)."""
        return float(self.TF[P.TF_FNOW])

    def set_shares(self, shares: np.ndarray) -> None:
        """Each leg's fraction of the push (normalised to sum 1; all must be positive)."""
        s = np.asarray(shares, float)
        if s.shape != (N_LEGS,) or not np.all(np.isfinite(s)) or np.any(s <= 0.0):
            raise ValueError(f"push shares must be 4 positive numbers, got {s}")
        self.shares[:] = s / s.sum()

    def start(self, t0_s: float) -> None:
        """Start the push profile at ``t0_s`` (s, controller time); the shares apply from then."""
        self.TF[P.TF_T0] = float(t0_s)

    def apply_protocol(self, protocol: dict) -> None:
        """Set the start and shares a run recorded (``scitdog.protocol`` metadata), for reruns."""
        sh = [protocol.get(f"push_share_{leg}") for leg in ("FL", "FR", "RL", "RR")]
        if all(v is not None for v in sh):
            self.set_shares(np.array(sh, float))
        if protocol.get("t_push_start_s") is not None:
            self.start(float(protocol["t_push_start_s"]))

    @property
    def started(self) -> bool:
        return math.isfinite(self.TF[P.TF_T0])


class StanceWeightSupport(_PushForce):
    """A share of the body weight through the feed-forward path for a drop (``inputs.body_weight_ff``):
    each leg whose foot is down (the controller's contact) pushes ``-w m g / 4`` along the world
    vertical, as every leg does in the impact experiment's stand before the push; a leg in the
    air pushes nothing. ``w = 0`` is the paper's setting (the springs carry the weight)."""

    def __init__(self, robot, fraction: float):
        self.w_body = float(fraction) * float(robot.body.total_mass_kg) * gravity_mps2(robot)
        self.TF = np.zeros(P.TF_SIZE)          # a push that never starts: the stand's share only
        self.TF[P.TF_T0], self.TF[P.TF_WBODY] = math.inf, self.w_body
        self.f = np.zeros((N_LEGS, 3))


def static_load_shares(x_des: np.ndarray, x: np.ndarray, k_vs: np.ndarray) -> np.ndarray:
    """Each leg's fraction of the vertical load in a quasi-static stance, from the virtual
    springs: ``F_z,i = K_vs,i (x_des,z,i - x_z,i)`` (the paper's eq. (9) spring at rest; the
    damper's term vanishes). Returns 4 fractions summing to 1 (NaN if any leg carries none)."""
    fz = np.asarray(k_vs, float) * (np.asarray(x_des, float).reshape(N_LEGS, 3)[:, 2]
                                    - np.asarray(x, float).reshape(N_LEGS, 3)[:, 2])
    tot = fz.sum()
    if not np.isfinite(tot) or tot == 0.0 or np.any(fz / tot <= 0.0):
        return np.full(N_LEGS, np.nan)
    return fz / tot


# -------------------------------------------------------------------------------- hooks
class ImpactHooks(Hooks):
    """The impact protocol on the plant: stand until settled (:class:`SettleDetector` on the true
    COM and joint speeds in simulation, on the kinematic height and motor speeds on hardware),
    then start the push; end the run ``inputs.after_push_s`` after the push start. A robot that
    has not settled by ``inputs.settle_timeout_s`` fails the run."""

    def __init__(self, exp, world, robot, ctrl, event, dt_s: float, label: str = ""):
        super().__init__()
        self.exp, self.world, self.ctrl, self.event = exp, world, ctrl, event
        self.dt, self.label = float(dt_s), label
        i = exp.inputs
        self.task = getattr(ctrl, "task_force", None)
        self.settle = SettleDetector(self.dt, float(i.settle_window_s), float(i.settle_com_speed_mps),
                                     float(i.settle_joint_speed_radps), float(i.settle_s),
                                     dim=3 if world is not None else 1)
        self.protocol.update(settle_window_s=self.settle.window_s, settle_com_speed_mps=self.settle.v_max,
                             settle_joint_speed_radps=self.settle.w_max)
        #: the protocol's state (:mod:`scitdog_cli.experiments.protocol`'s ``H``), written in place
        self.H = np.zeros(P.H_SIZE)
        H = self.H
        H[P.H_TPUSH0] = H[P.H_TTOUCH] = math.inf      # no push yet; no first touch after a flight
        H[P.H_T], H[P.H_AFTER_PUSH], H[P.H_DT] = float(i.push_duration_s), float(i.after_push_s), self.dt
        # the run ends the landing window (+ 0.25 s for the final stand) after the first touch
        H[P.H_AFTER_TOUCH] = float(getattr(exp.inputs, "landing_window_s", 1.0)) + 0.25
        H[P.H_TIMEOUT] = float(i.settle_timeout_s)

    @property
    def t_push0(self) -> float:
        return float(self.H[P.H_TPUSH0])

    @property
    def done(self) -> bool:       # type: ignore[override]
        return bool(self.H[P.H_DONE])

    @property
    def airborne(self) -> bool:
        return bool(self.H[P.H_AIR])

    @property
    def impact_seen(self) -> bool:
        return bool(self.H[P.H_IMPACT])

    @property
    def t_touch(self) -> float:
        return float(self.H[P.H_TTOUCH])

    def compiled(self):
        """What a compiled run segment needs to run this protocol without Python
        (:class:`~scitdog_cli.experiments.base.CompiledHooks`), or None: the push through the
        feed-forward path in simulation only (an external force goes through the world)."""
        if self.exp.inputs.mode != "feedforward" or self.world is None:
            return None
        st = self.settle
        return CompiledHooks(HOOKS_IMPACT, self.H, st.state, st.com_ring, st.wmax_ring)

    def before(self, t, obs, settle_ok: bool | None = None):
        """Before the step of ``t``: the settle test (``settle_ok``: its result when a compiled
        segment already fed this tick to the detector), then the push's events."""
        i = self.exp.inputs
        if not math.isfinite(self.H[P.H_TPUSH0]):
            self._settle_step(t, obs, settle_ok)
        ev = P.impact_before_events(self.H, float(t))
        if ev & P.E_PUSH_START:
            self.H[P.H_LOG_START] = 1.0
            how = ("each leg its share while its foot is down (feed-forward)" if i.mode == "feedforward"
                   else "external force through the COM")
            self.event(t, "INFO", f"push start: {i.profile} {i.peak_N:g} N peak for {i.push_duration_s:g} s ({how})")
        if i.mode == "external" and self.world is not None:
            F = (half_sine(t, self.t_push0, i.push_duration_s, i.peak_N, i.profile) if self.H[P.H_LOG_START]
                 else 0.0)
            self.world.set_external_force(np.array([0.0, 0.0, F]), through_com=True)
        if ev & P.E_PUSH_END:
            self.H[P.H_LOG_END] = 1.0
            self.event(t, "INFO", "push end")

    def after(self, t, obs):
        self.report_after(t, P.impact_after(self.H, float(t), obs.foot_contact))

    def report_after(self, t, events: int) -> None:
        """The events :func:`~scitdog_cli.experiments.protocol.impact_after` returned for ``t``."""
        if events & P.E_FLIGHT:
            self.event(t, "INFO", "flight: all feet off the ground")
        if events & P.E_IMPACT:
            self.event(t, "INFO", "impact detected: all four feet touch")

    def _settle_step(self, t, obs, ok: bool | None = None):
        """One tick of the settle phase, before the controller's step of tick ``t``: the state at
        ``t`` (true COM and joint speeds in simulation; kinematic height and motor speeds on
        hardware) decides whether the push starts now (``ok``: already decided)."""
        i = self.exp.inputs
        if ok is None and self.world is not None:
            tr = self.world.truth()
            ok = self.settle.update(t, tr["com_m"], tr["dq_load"])
        elif ok is None:   # hardware: the robot's own estimate of its height, the motor speeds
            sig = self.ctrl.sig
            h = kinematic_height(sig["x"][None, :], obs.imu_quat[None, :], obs.foot_contact[None, :])[0]
            ok = self.settle.update(t, np.array([h if np.isfinite(h) else 0.0]), obs.dq_motor)
        if ok:
            self.H[P.H_TPUSH0] = t
            if self.task is not None and hasattr(self.task, "start"):
                if i.push_shares == "static_load":
                    sig = self.ctrl.sig
                    sh = static_load_shares(sig["x_des"], sig["x"], sig["k_vs"])
                    if not np.all(np.isfinite(sh)):
                        raise ScitdogError(f"{self.exp.name}: cannot share the push by static load: a leg carries "
                                           "no load in the settled stand (use inputs.push_shares: equal)")
                    self.task.set_shares(sh)
                    self.protocol.update({f"push_share_{leg}": float(v) for leg, v in zip(LEGS, sh, strict=True)})
                self.task.start(t)
            self.protocol.update(t_push_start_s=t, settle_time_s=t, settle_speed_mps=self.settle.speed_mps,
                                 settle_joint_speed_max_radps=self.settle.joint_speed_radps)
            self.event(t, "INFO", f"settled after {t:.3f} s: COM speed {1e3 * self.settle.speed_mps:.2f} mm/s "
                                  f"< {1e3 * self.settle.v_max:g} mm/s, joint speeds < "
                                  f"{self.settle.w_max:g} rad/s over {1e3 * self.settle.window_s:g} ms")
        elif t >= float(i.settle_timeout_s) - 1e-9:
            raise ScitdogError(
                f"{self.exp.name}{' / ' + self.label if self.label else ''}: the robot did not settle within "
                f"inputs.settle_timeout_s = {float(i.settle_timeout_s):g} s (COM speed "
                f"{1e3 * self.settle.speed_mps:.2f} mm/s, limit {1e3 * self.settle.v_max:g} mm/s; joint speed "
                f"{self.settle.joint_speed_radps:.3f} rad/s, limit {self.settle.w_max:g} rad/s); raise the timeout "
                "or loosen inputs.settle_com_speed_mps / settle_joint_speed_radps")


class DropHooks(Hooks):
    def __init__(self, exp, event):
        super().__init__()
        self.exp, self.event, self.logged = exp, event, False
        self.protocol["t_push_start_s"] = 0.0

    def before(self, t, obs):
        if not self.logged:
            self.logged = True
            self.event(t, "INFO", f"drop from {self.exp.inputs.drop_height_m:g} m above standing height")

    def compiled(self):
        """Nothing to do per tick once the drop is logged (the first tick)."""
        return CompiledHooks(HOOKS_NONE) if self.logged else None


# -------------------------------------------------------------------------------- types
IMPACT_KEYS = ("flight", "touchdown_speed_mps", "knee_load_avg_peak_Nm", "knee_load_avg_peak_ratio",
               "knee_load_fluct_rms_Nm", "knee_load_settle_time_s", "com_drop_from_ref_max_m", "com_dip_below_stand_m",
               "com_settle_time_s", "wire_torque_max_landing_Nm", "wire_torque_max_flight_Nm", "jump_height_m",
               "landing_pitch_rad", "t_push_start_s", "upright")


class _Landing(ExperimentType):
    """What impact and drop share: metrics, series, figures, tables, study."""

    study = True
    series_over_seeds = True                       # the landing figures draw a band over the seeds
    #: the study tables (metric, title, scale, unit); the first three are the paired table's
    study_table = (("knee_load_avg_peak_Nm", "peak of the four-knee average load (the paper's (a) curve)", 1.0, "Nm"),
                   ("com_drop_from_ref_max_m", "largest COM drop below the commanded standing height (the paper's "
                                               "(b) curve, leg kinematics)", 1e3, "mm"),
                   ("com_dip_below_stand_m", "dynamic COM dip below the controller's own stand (true COM)", 1e3, "mm"),
                   ("touchdown_speed_mps", "touchdown speed (every landing metric depends on it)", 1.0, "m/s"),
                   ("knee_load_avg_peak_ratio", "knee load peak over the static load", 1.0, "-"),
                   ("knee_load_avg_peak_compliant_Nm", "knee load peak after the inertial spike", 1.0, "Nm"),
                   ("knee_load_fluct_rms_Nm", "knee load fluctuation after the spike (RMS about the static load)",
                    1.0, "Nm"),
                   ("knee_load_settle_time_s", "knee load settling time from the first touch", 1e3, "ms"),
                   ("com_settle_time_s", "COM settling time from the first touch", 1e3, "ms"),
                   ("com_static_sag_m", "static sag below the commanded height (gravity)", 1e3, "mm"),
                   ("knee_load_time_mean_Nm", "time mean of the knee load over 300 ms (momentum bookkeeping)", 1.0,
                    "Nm"),
                   ("wire_torque_max_landing_Nm", "largest wire torque in the landing", 1.0, "Nm"),
                   ("wire_torque_max_flight_Nm", "largest wire torque in flight (knee end-stop strikes)", 1.0, "Nm"),
                   ("jump_height_m", "jump height", 1e3, "mm"),
                   ("standing_com_height_m", "standing COM height (settled)", 1e3, "mm"),
                   ("landing_pitch_rad", "pitch at first touch", 1e3, "mrad"),
                   ("touchdown_stagger_s", "touchdown stagger", 1e3, "ms"))
    #: a run without a flight phase is "no flight" in a study table, never a landing
    landing = True
    ground_contacts = True
    metrics_channels = ("/outer", "/truth")        # metrics_impact reads no /inner

    def metrics(self, log):
        return metrics_impact(log)

    def explain(self, criterion: str, result: dict, metrics: dict) -> str:
        """The wire criteria per phase: a flight peak is a knee end-stop strike of the extending
        leg (when ``knee_endstop_flight`` says so), a landing peak the impact itself."""
        if criterion == "wire_intact_flight":
            peak = metrics.get("wire_torque_max_flight_Nm", float("nan"))
            if metrics.get("knee_endstop_flight") == 1.0:
                return (f"the {peak:.0f} Nm wire peak in flight is a knee end-stop strike: the extending leg "
                        "reaches its joint limit and the still-turning knee rotor twists the wire against the stop "
                        "(not a landing load; docs/RESULTS.md, 'The knee wire, by phase')")
            return f"the wire peaks at {peak:.0f} Nm in flight, before the touch"
        if criterion == "wire_intact_landing":
            peak = metrics.get("wire_torque_max_landing_Nm", float("nan"))
            v = metrics.get("touchdown_speed_mps", float("nan"))
            return f"the landing at {v:.2f} m/s loads a knee wire to {peak:.0f} Nm"
        return ""

    def series(self, view, metrics, label, controller):
        s = super().series(view, metrics, label, controller)
        outer, truth = view.channels["/outer"], view.channels["/truth"]
        inp = view.experiment["inputs"]
        z_stand = metrics.get("standing_com_height_m", float(truth["com"][0, 2]))
        h_kin = kinematic_height(outer["x"], outer["imu_quat"], outer["contact"] > 0.5)
        s.update(knee_avg=np.abs(truth["tau_wire"]).mean(axis=1), com_dev=truth["com"][:, 2] - z_stand,
                 # the paper's (b) curve: the kinematic height against the common commanded one
                 com_dev_ref=h_kin - float(metrics.get("com_ref_height_m", np.nan)),
                 k_vs=outer["k_vs"].mean(axis=1), k_d=outer["k_d"].mean(axis=1),
                 t_impact=float(metrics.get("t_impact_s", np.nan)),
                 t_first_touch=float(metrics.get("t_first_touch_s", np.nan)),
                 window=float(inp["impact_window_s"]), landing_window=float(inp.get("landing_window_s", 1.0)),
                 t_push=push_window(view), peak=float(inp.get("peak_N", 0.0)))
        return s

    def figures(self, rows, fig_dir: Path, prefix: str):
        """Per push peak and per drop height: the paper's Figs. 9-11 over the seeds
        (:func:`~scitdog_cli.analysis.plots.fig_landing`), and the summary over the peaks."""
        out: list[Path] = []

        def groups(sel) -> dict[str, list[dict]]:
            g: dict[str, list[dict]] = {}
            for r in rows:
                if sel(r) and r.get("_series"):
                    g.setdefault(r["controller"], []).append(r["_series"])
            return g

        peaks = sorted({r["params"].get("peak") for r in rows if "peak" in r["params"]})
        for p in peaks:
            fig_no = {200.0: "Fig. 9", 500.0: "Fig. 10", 800.0: "Fig. 11"}.get(p, "Figs. 9-11")
            out.append(plots.fig_landing(groups(lambda r, p=p: r["params"].get("peak") == p),
                                         fig_dir / f"{prefix}_peak{p:g}.png",
                                         title=f"impact, {p:g} N peak push ({fig_no} of the paper), aligned on the "
                                               "first touch"))
        if len(peaks) > 1:
            out.append(plots.fig_impact_summary(rows, fig_dir / f"{prefix}_summary.png"))
        for h in sorted({r["params"]["drop"] for r in rows if "drop" in r["params"]}):
            out.append(plots.fig_landing(groups(lambda r, h=h: r["params"].get("drop") == h),
                                         fig_dir / f"{prefix}_drop{h:g}.png",
                                         title=f"drop from {1e3 * h:g} mm: the same landing for every controller"))
        return out

    def log_figures(self, s, out, stem, label):
        return [fig_impact([s], out / f"{stem}_impact.png", title=label)] + super().log_figures(s, out, stem, label)

    def print_table(self, result, console) -> None:
        """The paper's comparison per controller and condition: the peak of the four-knee average
        load, the largest COM drop below the commanded height, and the touchdown speed they depend on."""
        from rich.markup import escape
        from rich.table import Table

        rows = result["rows"]
        key_p = "peak" if any("peak" in r["params"] for r in rows) else "drop"
        conds = sorted({r["params"][key_p] for r in rows if key_p in r["params"]})
        ctrls: list[str] = []
        for r in rows:
            if r["controller"] not in ctrls:
                ctrls.append(r["controller"])
        t = Table(title=escape("impact mitigation: knee = peak of the 4-knee average load [Nm], COM = largest drop "
                               "below the commanded height [mm] (lower is better; best per column in bold), "
                               "v_td = touchdown speed [m/s]"))
        t.add_column("controller", no_wrap=True)
        t.add_column(escape("K_vs [N/m]"))
        t.add_column(escape("K_d [N s/m]"))
        cell = {(r["controller"], r["params"].get(key_p)): r for r in rows}
        keys = (("knee_load_avg_peak_Nm", 1.0), ("com_drop_from_ref_max_m", 1e3), ("touchdown_speed_mps", 1.0))
        best = {}
        unit = "N" if key_p == "peak" else "m"
        for c in conds:
            t.add_column(f"{c:g} {unit} knee", justify="right")
            t.add_column(f"{c:g} {unit} COM", justify="right")
            t.add_column(f"{c:g} {unit} v_td", justify="right")
            for key, _ in keys[:2]:
                vals = [cell[(n, c)]["metrics"].get(key) for n in ctrls if (n, c) in cell]
                vals = [v for v in vals if isinstance(v, float) and math.isfinite(v)]
                if vals:
                    best[(c, key)] = min(vals)
        for n in ctrls:
            any_r = next(r for r in rows if r["controller"] == n)
            cfg = any_r.get("controller_config")
            vals = []
            for c in conds:
                r = cell.get((n, c))
                for key, sc in keys:
                    v = (r or {}).get("metrics", {}).get(key)
                    txt = fmt(v, sc, 3) if r else "-"
                    if r and (r.get("metrics") or {}).get("flight") == 0.0:
                        txt = "no flight"
                    elif r and isinstance(v, float) and best.get((c, key)) == v:
                        txt = f"[bold green]{txt}[/]"
                    if r and r.get("error"):
                        txt = "[red]failed[/]"
                    vals.append(txt)
            t.add_row(n, gain_text(cfg, "stiffness"), gain_text(cfg, "damping"), *vals)
        console.print(t)


class Impact(_Landing):
    name = "impact"
    push_key = "inputs.peak_N"
    inputs = Obj(name="ImpactInputs", fields={
        "peak_N": Num(**POS, hi=5000.0, unit="N"),
        "push_duration_s": Num(**POS, hi=2.0, unit="s"),
        "profile": Str(choices=("half_sine", "rect"), default="half_sine"),
        # the settled start: the push begins at the first tick after settle_s at which the COM
        # speed (over settle_window_s) is below settle_com_speed_mps and every joint speed below
        # settle_joint_speed_radps; not settled by settle_timeout_s = the run fails
        "settle_s": Num(lo=0.0, default=0.5, unit="s", doc="earliest push start"),
        "settle_timeout_s": Num(**POS, default=3.0, unit="s"),
        "settle_window_s": Num(**POS, default=0.05, hi=1.0, unit="s"),
        "settle_com_speed_mps": Num(**POS, default=0.002, unit="m/s"),
        "settle_joint_speed_radps": Num(**POS, default=0.05, unit="rad/s"),
        "after_push_s": Num(**POS, default=2.5, unit="s", doc="longest run after the push start (it ends "
                            "landing_window_s + 0.25 s after the first touch)"),
        # each leg's share of the push: its static load in the settled stand (through the COM),
        # or a quarter each
        "push_shares": Str(choices=("static_load", "equal"), default="static_load"),
        "body_weight_ff": Num(lo=0.0, hi=1.0, default=0.0),
        # how peak_N is read (ImpactPush): the four legs' total or each leg's; with or without the
        # body weight added to the push (peak_N then net of the weight)
        "push_peak_per": Str(choices=("total", "leg"), default="total"),
        "push_weight_term": Bool(default=False),
        "impact_window_s": Num(**POS, default=0.3, unit="s"),
        # the landing window: from the first touch until the load and the COM settled, at most
        # landing_window_s (metrics_impact); the settle bands
        "landing_window_s": Num(**POS, default=1.0, hi=10.0, unit="s"),
        "knee_settle_band_rel": Num(**POS, default=0.1, hi=1.0, doc="knee load band, fraction of the static load"),
        "com_settle_band_m": Num(**POS, default=0.005, hi=0.1, unit="m"),
        "mode": Str(choices=("feedforward", "external"), default="feedforward"),
        # the push peaks `scitdog compare` runs every controller at (paper: 200, 500, 800 N)
        "compare_peaks_N": List(item=Num(**POS, hi=5000.0, unit="N"), min_length=1, default=[200.0, 500.0, 800.0]),
    })
    key_metrics = IMPACT_KEYS
    # the experiment happened: the robot settled and pushed, all four feet left the ground, and
    # all four touched down again (each requirement needs the one before)
    requirements = (
        Requirement("no push", "the settled stand and the push", event="push start",
                    voids=("t_push_start_s", "jump_height_m")),
        Requirement("no flight", "a jump (all four feet off the ground)", metric="flight"),
        Requirement("no landing", "a landing (all four feet down again)", metric="t_impact_s"),
    )

    def check(self, exp, file):
        i = exp.inputs
        need_after = i.push_duration_s + max(i.impact_window_s, i.landing_window_s)
        if i.after_push_s < need_after:
            raise ConfigError(file, "inputs.after_push_s", f"expected >= push_duration_s + max(impact_window_s, "
                                                           f"landing_window_s) = {need_after:g} s, got "
                                                           f"{i.after_push_s:g}")
        if i.settle_timeout_s < i.settle_s + i.settle_window_s:
            raise ConfigError(file, "inputs.settle_timeout_s", f"expected >= settle_s + settle_window_s = "
                                                               f"{i.settle_s + i.settle_window_s:g} s, got {i.settle_timeout_s:g}")

    def params(self, exp, wire_comp=None):
        return {"peak": float(exp["inputs"]["peak_N"]), **super().params(exp, wire_comp)}

    def conditions(self, exp, overrides=(), *, compare=False, given=None):
        """``given`` peaks (``--peak``), else a peak set by ``--set inputs.peak_N``, else the file's
        ``compare_peaks_N`` for a comparison or its ``peak_N`` for a run."""
        peaks = given or [v for k, v in overrides if k == self.push_key] or (
            list(exp.inputs.compare_peaks_N) if compare else [exp.inputs.peak_N])
        return [Condition(overrides=((self.push_key, float(p)),)) for p in peaks]

    def task_force(self, exp, robot):
        return ImpactPush(robot, exp.inputs) if exp.inputs.mode == "feedforward" else None

    def compiled_ticks(self, exp) -> bool:
        """The push through the feed-forward path, the feet held: every tick compiles."""
        return exp.trajectory.type == "hold" and exp.inputs.mode == "feedforward"

    def hooks(self, exp, world, robot, *, ctrl, event, dt_s, label=""):
        return ImpactHooks(exp, world, robot, ctrl, event, dt_s, label)

    def duration_note(self, exp, duration: float) -> str:
        need = exp.inputs.settle_timeout_s + exp.inputs.after_push_s
        if duration < need - 1e-9:
            return (f"duration {duration:g} s < settle_timeout_s + after_push_s = {need:g} s: a slow settle leaves "
                    "no time for the push and the landing (their metrics are then NaN)")
        return ""


class Drop(_Landing):
    name = "drop"
    # the impact experiment without a push: the robot starts drop_height_m above its standing
    # height and falls onto its four feet (the same landing for every controller)
    inputs = Obj(name="DropInputs", fields={
        "drop_height_m": Num(**POS, hi=1.0, unit="m"),
        "impact_window_s": Num(**POS, default=0.3, unit="s"),
        # the landing window: from the first touch until the load and the COM settled, at most
        # landing_window_s (metrics_impact); the settle bands
        "landing_window_s": Num(**POS, default=1.0, hi=10.0, unit="s"),
        "knee_settle_band_rel": Num(**POS, default=0.1, hi=1.0, doc="knee load band, fraction of the static load"),
        "com_settle_band_m": Num(**POS, default=0.005, hi=0.1, unit="m"),
        # a share of the body weight through the feed-forward on the stance legs
        # (StanceWeightSupport; 0: the paper's setting, the springs carry the weight)
        "body_weight_ff": Num(lo=0.0, hi=1.0, default=0.0),
        # the heights `scitdog compare -e drop` runs every controller at (equal-energy landings)
        "compare_heights_m": List(item=Num(**POS, hi=1.0, unit="m"), min_length=1, default=[]),
    })
    key_metrics = ("touchdown_speed_mps", "knee_load_avg_peak_Nm", "knee_load_avg_peak_ratio", "knee_load_fluct_rms_Nm",
                   "knee_load_settle_time_s", "com_drop_from_ref_max_m", "com_dip_below_stand_m", "com_settle_time_s",
                   "wire_torque_max_landing_Nm", "touchdown_stagger_s", "upright")
    requirements = (Requirement("no landing", "a landing (all four feet down)", metric="t_impact_s"),)

    def setup(self, exp, robot, seed=None):
        return {"base_height_m": standing_height_m(robot) + float(exp.inputs.drop_height_m)}

    def params(self, exp, wire_comp=None):
        return {"drop": float(exp["inputs"]["drop_height_m"]), **super().params(exp, wire_comp)}

    def conditions(self, exp, overrides=(), *, compare=False, given=None):
        hs = given or [v for k, v in overrides if k == "inputs.drop_height_m"] or (
            (list(exp.inputs.compare_heights_m) or [exp.inputs.drop_height_m]) if compare else [exp.inputs.drop_height_m])
        return [Condition(overrides=(("inputs.drop_height_m", float(h)),)) for h in hs]

    def task_force(self, exp, robot):
        f = float(exp.inputs.body_weight_ff)
        return StanceWeightSupport(robot, f) if f > 0 else None

    def compiled_ticks(self, exp) -> bool:
        """The feet held, the stance support (if any) through the feed-forward path."""
        return exp.trajectory.type == "hold"

    def hooks(self, exp, world, robot, *, ctrl, event, dt_s, label=""):
        return DropHooks(exp, event)


register(Impact())
register(Drop())
