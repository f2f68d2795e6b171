"""Foot contact from joint torques (SCIT Dog has no foot sensors), and how well it detects.

The foot force a leg exerts on the ground follows from the measured joint torques through the
leg Jacobian: ``tau_meas - tau_g = J^T f`` (quasi-static; the legs are light), so
``f = J^-T (tau_meas - tau_g)`` with ``tau_g`` the legs' own gravity torque
(:mod:`scitdog_cli.model.leg_dynamics`, the controller's mass model). The ground pushes on the
foot with ``-f``; its normal component (along ``-g``: up) is the estimated normal force. A leg
is in contact when that force exceeds ``sensors.contact_on_N`` and leaves contact below
``sensors.contact_off_N`` (hysteresis). This is THE contact estimate of every backend (CAN and
simulation); ``sensors.contact: ideal`` replaces it with the simulator's true switch.

:func:`contact_detection_stats` compares an estimated contact sequence with the true one
(detection delays, false and missed detections): the metric of the estimator.
"""
from __future__ import annotations

import math

import numpy as np

from .. import N_LEGS
from ..model.kernel_cache import njit
from ..model.kinematics import LegGeometry, point_jac
from ..model.leg_dynamics import LegMassModel, gravity_point_torque

__all__ = ["TorqueContactEstimator", "contact_detection_stats", "contact_normal", "contact_update",
           "gravity_in_body"]


class TorqueContactEstimator:
    """``update(q, tau_measured, g_body)`` -> bool (4,) contact flags (see module docstring).

    ``q``, ``tau_measured`` joint space (12,) (the knee's on the motor end of the wire);
    ``g_body`` gravity in the body frame (m/s^2, from the IMU attitude), ``None`` = level trunk.
    Thresholds from ``robot.sensors.contact_on_N`` / ``contact_off_N`` unless given.
    """

    def __init__(self, robot, on_N: float | None = None, off_N: float | None = None):
        se = robot.sensors
        self.geom = LegGeometry.from_robot(robot)
        self.mass = LegMassModel.from_robot(robot)
        self.on_N = float(on_N if on_N is not None else getattr(se, "contact_on_N", 20.0))
        self.off_N = float(off_N if off_N is not None else getattr(se, "contact_off_N", 10.0))
        if self.off_N > self.on_N:
            raise ValueError(f"contact off threshold {self.off_N} N above the on threshold {self.on_N} N")
        g = float(getattr(robot.sim, "gravity_mps2", 9.81))
        self.contact = np.zeros(N_LEGS, dtype=bool)
        self.normal_force_N = np.zeros(N_LEGS)
        self._g = np.array([0.0, 0.0, -g])
        self._ghat = np.zeros(3)
        ma, mb, msd = self.mass.weighted_point
        self._ma, self._mb = float(ma), float(mb)
        self._msd = np.ascontiguousarray(msd, dtype=float)
        self._sd = np.ascontiguousarray(self.geom.side_d_m, dtype=float)
        self._cw = np.zeros(51)

    def reset(self) -> None:
        self.contact[:] = False
        self.normal_force_N[:] = 0.0

    def update(self, q_motor: np.ndarray, tau_measured: np.ndarray, g_body: np.ndarray | None = None) -> np.ndarray:
        """One estimate (:func:`contact_update`); returns ``contact``."""
        q = np.ascontiguousarray(np.reshape(q_motor, -1), dtype=float)
        tau = np.ascontiguousarray(np.reshape(tau_measured, -1), dtype=float)
        g = self._g if g_body is None else g_body
        contact_update(q, tau, float(g[0]), float(g[1]), float(g[2]), self.geom.l1_m, self.geom.l2_m, self._ma,
                       self._mb, self._sd, self._msd, self.on_N, self.off_N, self._cw, self.normal_force_N,
                       self.contact)
        return self.contact


# ----------------------------------------------------------------------------- compiled kernels

@njit
def contact_normal(J, rhs, ghat, fn):
    """Normal foot force of each leg from ``J^T f = rhs`` (Cramer's rule on the 3x3 system,
    ``A = J^T``) and ``fn = f . ghat``. A singular leg (stretched straight) gives NaN."""
    for l in range(J.shape[0]):
        a00 = J[l, 0, 0]; a01 = J[l, 1, 0]; a02 = J[l, 2, 0]
        a10 = J[l, 0, 1]; a11 = J[l, 1, 1]; a12 = J[l, 2, 1]
        a20 = J[l, 0, 2]; a21 = J[l, 1, 2]; a22 = J[l, 2, 2]
        b0 = rhs[l, 0]; b1 = rhs[l, 1]; b2 = rhs[l, 2]
        m0 = a11 * a22 - a12 * a21
        m1 = a10 * a22 - a12 * a20
        m2 = a10 * a21 - a11 * a20
        det = a00 * m0 - a01 * m1 + a02 * m2
        if det == 0.0:
            fn[l] = math.nan
            continue
        n0 = b1 * a22 - a12 * b2
        n1 = b1 * a21 - a11 * b2
        n2 = a10 * b2 - b1 * a20
        x0 = (b0 * m0 - a01 * n0 + a02 * n1) / det
        x1 = (a00 * n0 - b0 * m1 + a02 * n2) / det
        x2 = (-a00 * n1 - a01 * n2 + b0 * m2) / det
        fn[l] = x0 * ghat[0] + x1 * ghat[1] + x2 * ghat[2]


@njit
def gravity_in_body(qw, qx, qy, qz, g):
    """Gravity ``R^T [0, 0, -g]`` in the body frame of the attitude quaternion ``(w, x, y, z)``
    (the estimator's input from the IMU)."""
    gb0 = -g * 2.0 * (qx * qz - qw * qy)
    gb1 = -g * 2.0 * (qy * qz + qw * qx)
    gb2 = -g * (1.0 - 2.0 * (qx * qx + qy * qy))
    return gb0, gb1, gb2


@njit
def contact_update(q, tau, gb0, gb1, gb2, l1, l2, ma, mb, sd, msd, on_N, off_N, cw, fn, contact):
    """:meth:`TorqueContactEstimator.update` (module docstring): per leg the foot Jacobian and the
    legs' own gravity torque (the mass-weighted point ``(ma, mb)``, ``msd``), ``f`` from
    ``J^T f = tau - tau_g`` (:func:`contact_normal`), its component along ``-g``, and the
    hysteresis (a non-finite force keeps the state). ``q``, ``tau``: (12,) joint space;
    ``sd``, ``msd``: (4,); ``cw`` (51,) scratch; ``fn``, ``contact``: (4,) written."""
    inv = 1.0 / math.sqrt(gb0 * gb0 + gb1 * gb1 + gb2 * gb2)
    Jc = cw[0:36].reshape((4, 3, 3))
    rhs = cw[36:48].reshape((4, 3))
    gh = cw[48:51]
    gh[0] = gb0 * inv
    gh[1] = gb1 * inv
    gh[2] = gb2 * inv
    for l in range(4):
        j0 = 3 * l
        q0 = q[j0]
        q1 = q[j0 + 1]
        q2 = q[j0 + 2]
        s0 = math.sin(q0)
        c0 = math.cos(q0)
        s1 = math.sin(q1)
        c1 = math.cos(q1)
        q12 = q1 + q2
        s12 = math.sin(q12)
        c12 = math.cos(q12)
        px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = point_jac(s0, c0, s1, c1, s12, c12, l1, l2, sd[l])
        Jc[l, 0, 0] = 0.0
        Jc[l, 0, 1] = j01
        Jc[l, 0, 2] = j02
        Jc[l, 1, 0] = j10
        Jc[l, 1, 1] = j11
        Jc[l, 1, 2] = j12
        Jc[l, 2, 0] = j20
        Jc[l, 2, 1] = j21
        Jc[l, 2, 2] = j22
        mx, my, mz, m10, m20, m01, m11, m21, m02, m12, m22 = point_jac(s0, c0, s1, c1, s12, c12, ma, mb, msd[l])
        g0, g1, g2 = gravity_point_torque(gb0, gb1, gb2, m10, m20, m01, m11, m21, m02, m12, m22)
        rhs[l, 0] = tau[j0] - g0
        rhs[l, 1] = tau[j0 + 1] - g1
        rhs[l, 2] = tau[j0 + 2] - g2
    contact_normal(Jc, rhs, gh, fn)
    for l in range(4):
        f = fn[l]
        if math.isfinite(f):
            contact[l] = (f > off_N) if contact[l] else (f > on_N)


def _edges(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of rising and falling edges of a bool sequence (sample where the new value starts)."""
    d = np.diff(x.astype(np.int8))
    return np.flatnonzero(d == 1) + 1, np.flatnonzero(d == -1) + 1


def contact_detection_stats(t_s, estimated, true) -> dict:
    """How an estimated contact sequence detects the true one.

    ``t_s`` (N,) sample times [s]; ``estimated``, ``true`` (N,) or (N, legs), truthy = contact.
    Per leg, every true touchdown (a rising edge of ``true``) is matched with the first rising
    edge of ``estimated`` at or after it and before the true lift-off that ends that contact
    (an estimate already in contact at the true touchdown counts as delay 0). For a detected
    contact, the lift-off delay is the time from the true lift-off to the first falling edge of
    ``estimated`` after the detection (negative: released early). A true touchdown with no
    match is *missed*; a rising edge of
    ``estimated`` whose estimated-contact interval never overlaps true contact is a *false
    touchdown* (the estimator saw a contact that was not there).

    Returns (numbers over all legs; ``nan`` where nothing was matched)::

        touchdown_delay_mean_s, touchdown_delay_max_s   detection delay of true touchdowns
        liftoff_delay_mean_s, liftoff_delay_max_s       release delay of the detected contacts
        touchdowns, missed_touchdowns, false_touchdowns counts
        false_contact_fraction   share of samples with estimated contact and no true contact
        missed_contact_fraction  share of samples with true contact and no estimated contact
        per_leg                  list of dicts with the counts and delays of each leg
    """
    t = np.asarray(t_s, float)
    est = np.asarray(estimated).astype(bool)
    tru = np.asarray(true).astype(bool)
    if est.shape != tru.shape or est.shape[0] != t.shape[0]:
        raise ValueError("contact_detection_stats: t_s, estimated and true must have matching lengths")
    if est.ndim == 1:
        est, tru = est[:, None], tru[:, None]
    n = t.shape[0]
    td_all, lo_all, per_leg = [], [], []
    missed = false = touchdowns = 0
    for leg in range(est.shape[1]):
        e, g = est[:, leg], tru[:, leg]
        e_up, e_dn = _edges(e)
        g_up, g_dn = _edges(g)
        td, lo, m_leg = [], [], 0
        for i in g_up:
            end = g_dn[g_dn > i]
            end = int(end[0]) if end.size else n
            if e[i]:
                rise = i                       # already (estimated) in contact: detected at once
                td.append(0.0)
            else:
                cand = e_up[(e_up >= i) & (e_up < end)]
                if not cand.size:
                    m_leg += 1
                    continue
                rise = int(cand[0])
                td.append(float(t[rise] - t[i]))
            if end < n:                        # the detected contact's release vs the true lift-off
                fall = e_dn[e_dn > rise]
                if fall.size:
                    lo.append(float(t[int(fall[0])] - t[end]))
        # false touchdowns: estimated intervals without any true contact inside
        f_leg = 0
        for i in e_up:
            end = e_dn[e_dn > i]
            end = int(end[0]) if end.size else n
            if not g[i:end].any():
                f_leg += 1
        per_leg.append({"touchdowns": int(g_up.size), "missed_touchdowns": m_leg, "false_touchdowns": f_leg,
                        "touchdown_delay_s": td, "liftoff_delay_s": lo})
        td_all += td
        lo_all += lo
        missed += m_leg
        false += f_leg
        touchdowns += int(g_up.size)

    def _stat(x, fn):
        return float(fn(x)) if len(x) else float("nan")

    return {
        "touchdown_delay_mean_s": _stat(td_all, np.mean), "touchdown_delay_max_s": _stat(td_all, np.max),
        "liftoff_delay_mean_s": _stat(lo_all, np.mean), "liftoff_delay_max_s": _stat(lo_all, np.max),
        "touchdowns": touchdowns, "missed_touchdowns": missed, "false_touchdowns": false,
        "false_contact_fraction": float(np.mean(est & ~tru)),
        "missed_contact_fraction": float(np.mean(tru & ~est)),
        "per_leg": per_leg,
    }
