"""CPG gaits on the ground (beyond the paper's experiments): the same stack walking."""
from __future__ import annotations

import numpy as np

from .. import N_LEGS
from ..config.spec import Num, Obj
from ..registry import register
from .base import ExperimentType, gravity_mps2, roll_pitch_yaw


class BodyWeightSupport:
    """Feed-forward share of the body weight on the stance legs (``-w m g / n_stance`` each)."""

    def __init__(self, robot, fraction: float):
        self.w_body = float(fraction) * float(robot.body.total_mass_kg) * gravity_mps2(robot)
        self.f = np.zeros((N_LEGS, 3))

    def __call__(self, t_s: float, contact: np.ndarray, R: np.ndarray | None = None, *_state) -> np.ndarray:
        self.f.fill(0.0)
        n = int(contact.sum())
        if n:
            world = np.array([0.0, 0.0, -self.w_body / n])
            self.f[contact] = world if R is None else R.T @ world
        return self.f


class Locomotion(ExperimentType):
    name = "locomotion"
    inputs = Obj(name="LocomotionInputs", fields={
        "settle_s": Num(lo=0.0, default=0.5, unit="s"),
        "body_weight_ff": Num(lo=0.0, hi=1.0, default=1.0),
    })
    key_metrics = ("speed_mps", "speed_planned_mps", "body_height_std_m", "roll_max_rad", "pitch_max_rad",
                   "knee_load_mean_Nm", "upright")

    def task_force(self, exp, robot):
        f = float(exp.inputs.body_weight_ff)
        return BodyWeightSupport(robot, f) if f > 0 else None

    def metrics(self, log):
        """CPG gait on the ground, from one gait period after ``settle_s``: mean forward speed
        of the COM, lateral and yaw drift, body height mean and std, max roll and pitch, knee load
        mean and peak, the measured duty factor against the planned one."""
        truth = log.ch("/truth")
        t = truth["t_s"].ravel()
        traj = log.experiment["trajectory"]
        t0 = float(log.experiment["inputs"]["settle_s"]) + float(traj["period_s"])
        sel = t >= t0
        if sel.sum() < 2:
            return {"speed_mps": float("nan")}
        com = truth["com"][sel]
        dur = t[sel][-1] - t[sel][0]
        roll, pitch, yaw = roll_pitch_yaw(truth["trunk_quat_wxyz"][sel])
        knee = np.abs(truth["tau_wire"][sel])
        contact = truth["contact"][sel] > 0.5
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


register(Locomotion())
