"""The paper's four experiments: what each sets up, drives every tick, and measures.

An experiment *type* is code (this module); an *experiment* is data (``experiments/*.yaml``).
Metrics are computed from a finished log (:class:`LogView`: channel -> field -> array), the same
function for ``scitdog run`` and ``scitdog replay``, so a log always reproduces its numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .. import N_LEGS
from ..config.spec import to_plain

G = 9.81


@dataclass
class LogView:
    """Logged signals by channel and field (numpy arrays), plus the run's resolved config."""

    channels: dict[str, dict[str, np.ndarray]]
    experiment: dict
    controller: dict | None
    robot: dict
    params: dict = field(default_factory=dict)

    def ch(self, topic: str) -> dict[str, np.ndarray]:
        return self.channels[topic]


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
    from ..model.kinematics import LegGeometry, foot_position

    geom = LegGeometry.from_robot(robot)
    q = np.tile(np.asarray(robot.leg.stand_q_rad, float), (N_LEGS, 1))
    return foot_position(q, geom)


def make_trajectory(robot, traj_cfg, t0_s: float = 0.0):
    from ..control import cpg
    from ..model.kinematics import LegGeometry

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


# ------------------------------------------------------------------------------ metrics
def _after(t: np.ndarray, t0: float) -> np.ndarray:
    return t >= t0 - 1e-12


def metrics_pi_torque(log: LogView) -> dict[str, float]:
    """Torque tracking of the inner loop (paper Fig. 7) from the 5 kHz channel."""
    from ..control.inner_loop import torque_tracking_metrics

    inner = log.ch("/inner")
    inp = log.experiment["inputs"]
    j = int(inp["joint"])
    K_I = float(log.robot["motor"]["K_I_NmPerA"])
    t = inner["t_s"].ravel()
    tau_ref = inner["i_des"][:, j] * K_I
    tau_out = inner["tau_out"][:, j]
    sel = _after(t, 0.2)  # skip the start-up transient
    m = torque_tracking_metrics(t[sel], tau_ref[sel] - inp.get("offset_Nm", 0.0),
                                tau_out[sel] - inp.get("offset_Nm", 0.0), float(inp["freq_hz"]))
    out = {"torque_err_rms_Nm": m["rms_error_Nm"], "torque_err_max_Nm": m["max_abs_error_Nm"],
           "torque_gain": m["gain"], "torque_phase_deg": m["phase_deg"]}
    if "tau_wire" in inner and j % 3 == 2:
        tw = inner["tau_wire"][:, j // 3]
        mw = torque_tracking_metrics(t[sel], tau_ref[sel], tw[sel], float(inp["freq_hz"]))
        out.update({"joint_torque_gain": mw["gain"], "joint_torque_phase_deg": mw["phase_deg"],
                    "joint_torque_err_rms_Nm": mw["rms_error_Nm"]})
    return out


def metrics_sine_tracking(log: LogView) -> dict[str, float]:
    """Radial tracking error of the suspended legs (paper Fig. 8), true foot vs desired."""
    outer, truth = log.ch("/outer"), log.ch("/truth")
    traj = log.experiment["trajectory"]
    legs = list(traj["legs"])
    t = outer["t_s"].ravel()
    t0 = float(log.experiment["inputs"]["settle_s"]) + 0.5 / float(traj["freq_hz"])
    sel = _after(t, t0)
    r_des = outer["r_des"][sel][:, legs]
    r_true = truth["r_true"][sel][:, legs]
    r_enc = outer["r"][sel][:, legs]
    e = r_des - r_true
    e_enc = r_des - r_enc
    if e.size == 0:   # run shorter than the metric window
        nan = float("nan")
        return {k: nan for k in ("tracking_err_max_m", "tracking_err_rms_m", "tracking_err_encoder_max_m",
                                 "tracking_err_encoder_rms_m", "k_vs_mean_Npm")}
    return {"tracking_err_max_m": float(np.max(np.abs(e))),
            "tracking_err_rms_m": float(np.sqrt(np.mean(e ** 2))),
            "tracking_err_encoder_max_m": float(np.max(np.abs(e_enc))),
            "tracking_err_encoder_rms_m": float(np.sqrt(np.mean(e_enc ** 2))),
            "k_vs_mean_Npm": float(np.mean(outer["k_vs"][sel][:, legs]))}


def desired_spring_force(controller: dict, e_m: np.ndarray) -> np.ndarray:
    """Desired characteristic F = K_des(e) e of the controller's stiffness schedule."""
    from ..control.gains import make_schedule

    k = make_schedule(controller["stiffness"]).evaluate(np.asarray(e_m, float))
    return k * e_m


def metrics_spring(log: LogView) -> dict[str, float]:
    """Force vs radial deviation of the pressed leg against the desired characteristic (Fig. 6)."""
    outer, truth = log.ch("/outer"), log.ch("/truth")
    leg = int(log.experiment["inputs"]["leg"])
    f = truth["grf"][:, 3 * leg + 2]        # ground (plate) pushing up on the foot
    e_true = outer["r_des"][:, leg] - truth["r_true"][:, leg]
    e_enc = outer["e_r"][:, leg]
    inp = log.experiment["inputs"]
    t = outer["t_s"].ravel()
    t_ramp_end = float(inp["settle_s"]) + (float(inp["compression_m"]) + 0.005) / float(inp["speed_mps"])
    # the quasi-static sweep only: plate moving, foot loaded (the final hold shows static friction)
    sel = (f > 0.2) & (e_true > 0.005) & (t <= t_ramp_end)
    if sel.sum() < 10:
        return {"spring_force_err_rel": float("nan"), "spring_samples": float(sel.sum())}
    f_des = desired_spring_force(log.controller, e_true[sel])
    f_des_enc = desired_spring_force(log.controller, e_enc[sel])
    err = f[sel] - f_des
    rel = float(np.sqrt(np.mean(err ** 2)) / max(np.sqrt(np.mean(f_des ** 2)), 1e-9))
    rel_enc = float(np.sqrt(np.mean((f[sel] - f_des_enc) ** 2)) / max(np.sqrt(np.mean(f_des_enc ** 2)), 1e-9))
    # least-squares stiffness through the origin, for the linear spring's reading
    k_fit = float(np.dot(e_true[sel], f[sel]) / np.dot(e_true[sel], e_true[sel]))
    return {"spring_force_err_rel": rel, "spring_force_err_rel_encoder": rel_enc,
            "spring_k_fit_Npm": k_fit, "spring_e_max_m": float(e_true[sel].max()),
            "spring_force_max_N": float(f[sel].max()), "spring_samples": float(sel.sum())}


def _push_window(inp: dict) -> tuple[float, float]:
    """(start, end) of the push; a drop has none (the fall starts at t = 0)."""
    if "drop_height_m" in inp:
        return 0.0, 0.0
    t0 = float(inp["settle_s"])
    return t0, t0 + float(inp["push_duration_s"])


def impact_window(log: LogView) -> tuple[float, float, dict]:
    """Impact start: first time after the push when all four feet touch again (paper Sec. 4.C).

    Returns (t_impact, t_push_end, info). If the feet never all left the ground, the impact
    is taken at the end of the push (no flight phase), and ``info['flight']`` is False.
    """
    truth = log.ch("/truth")
    t = truth["t_s"].ravel()
    inp = log.experiment["inputs"]
    t_push0, t_push1 = _push_window(inp)
    contact = truth["contact"] > 0.5
    all_c = contact.all(axis=1)
    any_c = contact.any(axis=1)
    after = t >= t_push0
    lost = np.nonzero(after & ~all_c)[0]
    info = {"flight": False, "t_takeoff_s": float("nan"), "t_all_air_s": float("nan"),
            "t_first_touch_s": t_push1}
    if lost.size:
        info["t_takeoff_s"] = float(t[lost[0]])
        air = np.nonzero(after & ~any_c)[0]
        if air.size:
            info["flight"] = True
            info["t_all_air_s"] = float(t[air[0]])
        k0 = air[0] if air.size else lost[0]
        first = np.nonzero((np.arange(t.size) > k0) & any_c & (t >= t_push1))[0]
        if first.size:
            info["t_first_touch_s"] = float(t[first[0]])
        back = np.nonzero((np.arange(t.size) > k0) & all_c & (t >= t_push1))[0]
        if back.size:
            return float(t[back[0]]), t_push1, info
    return t_push1, t_push1, info


def metrics_impact(log: LogView) -> dict[str, float]:
    """Knee load, COM deviation, settling and posture around the landing (paper Figs. 9-11)."""
    truth, outer = log.ch("/truth"), log.ch("/outer")
    t = truth["t_s"].ravel()
    inp = log.experiment["inputs"]
    t_imp, t_push1, info = impact_window(log)
    win = float(inp["impact_window_s"])
    t_push0, _ = _push_window(inp)
    drop = "drop_height_m" in inp
    knee = np.abs(truth["tau_wire"])                 # (N, 4) wire torque = knee load
    com_z = truth["com"][:, 2]
    pre = (t >= max(t_push0 - 0.2, 0.0)) & (t < t_push0)
    if drop:   # no standing phase before: the standing height is where it settles at the end
        z_stand = float(np.mean(com_z[t >= t[-1] - 0.2]))
    else:
        z_stand = float(np.mean(com_z[pre])) if pre.any() else float(com_z[0])
    w = (t >= t_imp) & (t < t_imp + win)
    wl = (t >= info["t_first_touch_s"]) & (t < t_imp + win)
    post = t >= t_imp
    quat = truth["trunk_quat_wxyz"]
    w_, x_, y_, z_ = quat.T
    roll = np.arctan2(2 * (w_ * x_ + y_ * z_), 1 - 2 * (x_ * x_ + y_ * y_))
    pitch = np.arcsin(np.clip(2 * (w_ * y_ - z_ * x_), -1, 1))
    upright = bool(np.max(np.abs(roll)) < 0.5 and np.max(np.abs(pitch)) < 0.5)
    dev = com_z[post] - z_stand
    # settling: last time |z - z_final| > 5 mm, z_final = mean over the last 0.2 s
    tail = t >= t[-1] - 0.2
    z_final = float(np.mean(com_z[tail])) if tail.any() else float("nan")
    outside = np.nonzero(post & (np.abs(com_z - z_final) > 0.005))[0]
    settle = float(t[outside[-1]] - t_imp) if outside.size else 0.0
    kvs = outer["k_vs"]
    kd = outer["k_d"]
    to = outer["t_s"].ravel()
    wo = (to >= t_imp) & (to < t_imp + win)
    after_push = com_z[t >= t_push0]
    jump = float(np.max(after_push) - z_stand) if after_push.size else float("nan")
    # what the robot itself would report (paper: "COM height is estimated from leg kinematics"):
    # hip height above the stance feet from motor-side encoders, rotated by the IMU attitude
    h_kin = _kinematic_height(outer)
    ok = np.isfinite(h_kin)
    pre_o = ((to >= to[-1] - 0.2) if drop else (to >= max(t_push0 - 0.2, 0.0)) & (to < t_push0)) & ok
    post_o = (to >= t_imp) & ok
    kin_dev = (float(np.max(np.abs(h_kin[post_o] - np.mean(h_kin[pre_o]))))
               if pre_o.any() and post_o.any() else float("nan"))
    m = {
        "knee_load_peak_Nm": float(knee[w].max()) if w.any() else float("nan"),
        # from the first foot's touchdown: staggered landings load single knees before the
        # paper's impact start (all four feet down)
        "knee_load_peak_landing_Nm": float(knee[wl].max()) if wl.any() else float("nan"),
        "t_first_touch_s": float(info["t_first_touch_s"]),
        "knee_load_mean_Nm": float(knee[w].mean()) if w.any() else float("nan"),
        "com_deviation_max_m": float(np.max(np.abs(dev))) if dev.size else float("nan"),
        "com_deviation_kin_max_m": kin_dev,
        "com_sag_max_m": float(max(0.0, -np.min(dev))) if dev.size else float("nan"),
        "com_steady_offset_m": float(z_final - z_stand),
        "standing_com_height_m": z_stand,
        "settling_time_s": settle,
        "upright": float(upright),
        "roll_max_rad": float(np.max(np.abs(roll))),
        "pitch_max_rad": float(np.max(np.abs(pitch))),
        "jump_height_m": jump,
        "flight": float(info["flight"]),
        "t_impact_s": t_imp,
        "k_vs_min_Npm": float(kvs[wo].min()) if wo.any() else float("nan"),
        "k_vs_max_Npm": float(kvs[wo].max()) if wo.any() else float("nan"),
        "k_d_min_Nspm": float(kd[wo].min()) if wo.any() else float("nan"),
        "k_d_max_Nspm": float(kd[wo].max()) if wo.any() else float("nan"),
        "grf_peak_N": float(np.max(truth["grf"][w][:, 2::3].sum(axis=1))) if w.any() else float("nan"),
    }
    return m


def _kinematic_height(outer) -> np.ndarray:
    """Trunk height above the stance feet estimated from encoders + IMU, per outer tick (NaN in flight)."""
    x = outer["x"].reshape(-1, N_LEGS, 3)
    q = outer["imu_quat"]
    w, a, b, c = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    # third row of R(q): world z of a body-frame vector
    r20, r21, r22 = 2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)
    z = r20[:, None] * x[..., 0] + r21[:, None] * x[..., 1] + r22[:, None] * x[..., 2]
    contact = outer["contact"] > 0.5
    n = contact.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = -(np.where(contact, z, 0.0).sum(axis=1)) / n
    h[n == 0] = np.nan
    return h


def metrics_locomotion(log: LogView) -> dict[str, float]:
    """CPG gait on the ground: speed, body height and attitude, knee load, foot slip."""
    truth, outer = log.ch("/truth"), log.ch("/outer")
    t = truth["t_s"].ravel()
    t0 = float(log.experiment["inputs"]["settle_s"]) + float(log.experiment["trajectory"]["period_s"])
    sel = t >= t0
    if sel.sum() < 2:
        return {"speed_mps": float("nan")}
    com = truth["com"][sel]
    dur = t[sel][-1] - t[sel][0]
    w_, x_, y_, z_ = truth["trunk_quat_wxyz"][sel].T
    roll = np.arctan2(2 * (w_ * x_ + y_ * z_), 1 - 2 * (x_ * x_ + y_ * y_))
    pitch = np.arcsin(np.clip(2 * (w_ * y_ - z_ * x_), -1, 1))
    yaw = np.arctan2(2 * (w_ * z_ + x_ * y_), 1 - 2 * (y_ * y_ + z_ * z_))
    knee = np.abs(truth["tau_wire"][sel])
    contact = truth["contact"][sel] > 0.5
    traj = log.experiment["trajectory"]
    return {
        "speed_mps": float((com[-1, 0] - com[0, 0]) / dur),
        "lateral_drift_m": float(com[-1, 1] - com[0, 1]),
        "yaw_drift_rad": float(yaw[-1] - yaw[0]),
        "body_height_mean_m": float(com[:, 2].mean()),
        "body_height_std_m": float(com[:, 2].std()),
        "roll_max_rad": float(np.abs(roll).max()),
        "pitch_max_rad": float(np.abs(pitch).max()),
        "upright": float(np.abs(roll).max() < 0.5 and np.abs(pitch).max() < 0.5),
        "knee_load_mean_Nm": float(knee.mean()),
        "knee_load_peak_Nm": float(knee.max()),
        "duty_measured": float(contact.mean()),
        "duty_planned": float(traj["duty_factor"]),
        "speed_planned_mps": float(traj["step_length_m"]) / (float(traj["duty_factor"]) * float(traj["period_s"])),
    }


METRICS: dict[str, Callable[[LogView], dict]] = {
    "pi_torque": metrics_pi_torque,
    "sine_tracking": metrics_sine_tracking,
    "spring_characteristic": metrics_spring,
    "impact": metrics_impact,
    "drop": metrics_impact,
    "locomotion": metrics_locomotion,
}


def evaluate_criteria(criteria: dict, metrics: dict) -> dict[str, dict]:
    """Pass/fail of each criterion in the experiment file (missing or NaN metric = fail)."""
    out = {}
    for name, rule in criteria.items():
        v = metrics.get(name)
        lo, hi = float(rule["min"]), float(rule["max"])
        ok = v is not None and isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi
        out[name] = {"value": v, "min": lo, "max": hi, "pass": bool(ok), "claim": rule.get("claim", "")}
    return out


# ----------------------------------------------------------------------- task forces etc.
def half_sine(t: float, t0: float, T: float, peak: float, profile: str) -> float:
    if t < t0 or t >= t0 + T:
        return 0.0
    if profile == "rect":
        return peak
    return peak * math.sin(math.pi * (t - t0) / T)


class BodyWeightSupport:
    """Feed-forward share of the body weight on the stance legs (``-w m g / n_stance`` each)."""

    def __init__(self, robot, fraction: float):
        self.w_body = float(fraction) * float(robot.body.total_mass_kg) * G
        self.f = np.zeros((N_LEGS, 3))

    def __call__(self, t_s: float, contact: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        self.f.fill(0.0)
        n = int(contact.sum())
        if n:
            world = np.array([0.0, 0.0, -self.w_body / n])
            self.f[contact] = world if R is None else R.T @ world
        return self.f


class ImpactPush:
    """The impact experiment's vertical force profile, applied through the feed-forward path:
    each stance leg pushes the ground with ``-F(t)/n_stance`` (paper Sec. 4.C), plus an optional
    share of the body weight (``body_weight_ff``)."""

    def __init__(self, robot, inputs):
        self.t0 = float(inputs.settle_s)
        self.T = float(inputs.push_duration_s)
        self.peak = float(inputs.peak_N)
        self.profile = inputs.profile
        self.w_body = float(inputs.body_weight_ff) * float(robot.body.total_mass_kg) * G
        self.f = np.zeros((N_LEGS, 3))
        self.F_now = 0.0
        self._world = np.zeros(3)
        self._body = np.zeros(3)

    def __call__(self, t_s: float, contact: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        self.f.fill(0.0)
        n = int(contact.sum())
        F = half_sine(t_s, self.t0, self.T, self.peak, self.profile)
        self.F_now = F
        if n == 0:
            return self.f
        w = self._world
        w[2] = -(F + self.w_body) / n
        if R is None:
            self.f[contact] = w
        else:
            np.dot(R.T, w, out=self._body)
            self.f[contact] = self._body
        return self.f
