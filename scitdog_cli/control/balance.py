"""Stance-phase balance (a virtual model through ``J^T f``) and Raibert-style foot placement.

**Beyond the paper.** The paper's controller is compliance only (paper eq. (9)) plus the
feed-forward of eq. (7); the trunk's height and attitude are whatever the leg springs make of
them. This module adds, behind two config switches (``inputs.balance``,
``inputs.foot_placement`` of the gait experiment types), what legged-robot practice adds on top
(a virtual-model controller, Pratt et al.; Raibert's foot placement), so a study can show how
far compliance alone goes and what balance adds. Nothing here is a paper equation.

Everything is computed from what the robot measures: the foot positions and velocities of the
motor-side encoders (relative to each hip, body frame, the controller's ``law.x``/``law.xd``),
the IMU attitude ``R`` (body -> world) and gyro ``omega`` (body frame, rad/s), and the foot
contact estimate. No simulator truth.

**Stance estimate** (:class:`StanceEstimator`). Foot ``i`` relative to the trunk origin (the
hip plane's centre) ``p_i = hip_i + x_i`` (body frame, m). A stance foot is taken as fixed in
the world, so the trunk's velocity in the body frame is ``v = -(pdot_i + omega x p_i)``,
averaged over the feet in contact (m/s); the trunk's height above the stance feet is
``h = -mean_i (R p_i)_z`` (m, as the impact metrics' kinematic height) and its vertical speed
``hdot = (R v)_z``. Roll and pitch come from ``R`` (ZYX convention: ``roll = atan2(R21, R22)``,
``pitch = asin(-R20)``, rad). The forward/lateral velocity is low-pass filtered (first order,
``velocity_filter_hz``, exact discretisation) for the foot placement; with no foot in contact
the estimate is held.

**Balance law** (:class:`BalanceLaw`). A desired wrench on the trunk about its origin, from PD
terms (world z for the height, body x/y for the attitude):

* ``F_z = kp_height (h_ref - h) - kd_height hdot`` (N; world z), plus optionally
  ``F_fwd = kp_speed (v_cmd - v_x)`` along the trunk's heading (N);
* ``M_x = -kp_att roll - kd_att omega_x``, ``M_y = -kp_att pitch - kd_att omega_y``, ``M_z = 0``
  (Nm; body frame; restoring: a positive pitch, nose down, gets a nose-up moment).

The wrench is distributed over the ``n`` stance feet by the **minimum-norm least-squares**
solution (Moore-Penrose pseudo-inverse) of the stance feet's force-to-wrench map
``A g = W``, ``A = [[I, ..., I], [[p_1]x, ..., [p_n]x]]`` (6 x 3n; ``g_i`` = the ground's force on
foot ``i``, i.e. on the trunk): with three or four feet (not collinear) ``A`` has rank 6 and
``A g = W`` exactly, with the smallest forces that do it (no leg preferred, no tuning weights);
with two feet (the trot's diagonal) the moment about the line through them cannot be made by
point feet and the pseudo-inverse gives the least-squares best (N and Nm weighted alike). Why
not a weighted split: a fixed split (e.g. ``F / n`` per leg) cannot produce the attitude
moments, and per-leg weights would be tuning parameters with nothing to set them from. The
foot forces the controller adds as ``J^T f`` are ``f_i = -g_i`` (what the foot pushes on the
ground, body frame, like the body-weight feed-forward), each clipped to ``max_force_N`` in
norm (the friction cone and the wire: the trot's stance feet carry ``m g / 2`` = 74 N each of
body weight, the default 60 N stays below it, so the feet keep pushing down).

**Foot placement** (:class:`RaibertPlacement`). The touchdown foot position relative to the
stroke centre ``x0`` (the nominal foot), per axis (x forward, y left):
``d = T_stance / 2 * v + k_v (v - v_cmd)``, clipped to ``+-max_offset_m`` after the CPG's own
touchdown point is subtracted: the CPG already lands at ``x0 + L/2 = x0 + T_stance v_cmd / 2``,
so the shift added to it is ``Delta = clip((T_stance / 2 + k_v) (v - v_cmd))`` (``v_cmd_y = 0``).
It is blended in over the swing with the quintic smoothstep ``S(s)`` (``s`` = swing progress,
``S(0) = 0``, ``S(1) = 1``, ``S' = S'' = 0`` at both ends): ``x = x_cpg + Delta_lo + (Delta - Delta_lo) S(s)``
with ``Delta_lo`` the shift held through the stance before (constant in stance: the stance error
``x_des - x`` does not depend on it), so position, velocity and acceleration stay continuous.
"""
from __future__ import annotations

import math

import numpy as np

from .. import N_LEGS

__all__ = ["wrench_map", "distribute_wrench", "StanceEstimator", "BalanceLaw", "BalanceTask",
           "RaibertPlacement", "raibert_shift", "roll_pitch_of"]


def _skew(p: np.ndarray) -> np.ndarray:
    x, y, z = p
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def wrench_map(p_feet_m: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """The (6, 3n) map from the stance feet's forces ``g_i`` (on the trunk, N) at ``p_i`` (body
    frame, m, relative to the point the moment is about) to the wrench ``[F; M]`` (N, Nm):
    ``F = sum g_i``, ``M = sum p_i x g_i``. ``stance`` (4,) bool picks the feet, in leg order."""
    idx = np.flatnonzero(np.asarray(stance, bool))
    A = np.zeros((6, 3 * idx.size))
    for k, i in enumerate(idx):
        A[:3, 3 * k:3 * k + 3] = np.eye(3)
        A[3:, 3 * k:3 * k + 3] = _skew(np.asarray(p_feet_m, float)[i])
    return A


def distribute_wrench(wrench: np.ndarray, p_feet_m: np.ndarray, stance: np.ndarray,
                      out: np.ndarray | None = None) -> np.ndarray:
    """Forces ``g`` (4, 3) of the ground on the stance feet that make ``wrench`` = ``[F; M]`` (6,)
    on the trunk: the minimum-norm least-squares solution ``g = pinv(A) W`` (module docstring);
    zero rows for the feet not in stance (and all zero with no foot in stance).

    Computed as ``g = A^T pinv(A A^T) W`` (the same solution) on the 6 x 6 matrix
    ``B = A A^T = [[n I, -[c]x], [[c]x, sum(|p|^2 I - p p^T)]]`` (``c = sum p_i``), so
    ``g_i = l_F + l_M x p_i`` with ``l = pinv(B) W``: a 6 x 6 solve when ``B`` is regular (three or
    more feet, not collinear), its eigen-decomposition otherwise (two feet, the trot).
    """
    g = np.zeros((N_LEGS, 3)) if out is None else out
    g.fill(0.0)
    st = np.asarray(stance, bool)
    n = int(st.sum())
    if not n:
        return g
    P = np.asarray(p_feet_m, float)[st]
    c = P.sum(axis=0)
    B = np.zeros((6, 6))
    B[0, 0] = B[1, 1] = B[2, 2] = n
    cx = _skew(c)
    B[3:, :3] = cx
    B[:3, 3:] = -cx
    S = B[3:, 3:]
    S -= P.T @ P
    S[np.diag_indices(3)] += float(np.einsum("ij,ij->", P, P))
    W = np.asarray(wrench, float)
    lam = None
    if n >= 3:
        try:
            lam = np.linalg.solve(B, W)
            if not np.all(np.isfinite(lam)):
                lam = None
        except np.linalg.LinAlgError:
            lam = None
    if lam is None:
        ev, V = np.linalg.eigh(B)
        keep = ev > 1e-9 * ev[-1]
        lam = V[:, keep] @ ((V[:, keep].T @ W) / ev[keep])
    lf, lm = lam[:3], lam[3:]
    gs = np.empty_like(P)
    gs[:, 0] = lf[0] + lm[1] * P[:, 2] - lm[2] * P[:, 1]        # l_F + l_M x p_i
    gs[:, 1] = lf[1] + lm[2] * P[:, 0] - lm[0] * P[:, 2]
    gs[:, 2] = lf[2] + lm[0] * P[:, 1] - lm[1] * P[:, 0]
    g[st] = gs
    return g


def roll_pitch_of(R: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad, ZYX Euler angles) of the body -> world rotation ``R``."""
    return math.atan2(float(R[2, 1]), float(R[2, 2])), math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))


class StanceEstimator:
    """The trunk's state as the legs in stance and the IMU see it (module docstring).

    ``hip_pos_m`` (4, 3): the hips in the trunk frame (``LegGeometry.hip_pos_m``); ``dt_s`` the
    update period; ``velocity_filter_hz`` the first-order filter on the velocity used for the
    foot placement (``v_filt``). After :meth:`update`: ``n_stance``, ``height_m``, ``hdot_mps``,
    ``v_body_mps`` (3,) (unfiltered, body frame), ``v_filt_mps`` (3,), ``roll_rad``, ``pitch_rad``,
    ``p_feet_m`` (4, 3) feet relative to the trunk origin.
    """

    def __init__(self, hip_pos_m, dt_s: float, velocity_filter_hz: float = 10.0):
        self.hip = np.array(hip_pos_m, float).reshape(N_LEGS, 3)
        self.dt_s = float(dt_s)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * float(velocity_filter_hz) * self.dt_s)
        self.p_feet_m = np.zeros((N_LEGS, 3))
        self.v_body_mps = np.zeros(3)
        self.v_filt_mps = np.zeros(3)
        self.n_stance = 0
        self.height_m = math.nan
        self.hdot_mps = 0.0
        self.roll_rad = self.pitch_rad = 0.0
        self._v = np.zeros((N_LEGS, 3))
        self._primed = False

    def update(self, contact, R, feet_m, feet_vel_mps, gyro_radps) -> None:
        st = np.asarray(contact, bool)
        np.add(self.hip, feet_m, out=self.p_feet_m)
        self.roll_rad, self.pitch_rad = roll_pitch_of(R)
        n = int(st.sum())
        self.n_stance = n
        if n == 0:
            return
        w = np.asarray(gyro_radps, float)
        v, p = self._v, self.p_feet_m
        wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
        v[:, 0] = wy * p[:, 2] - wz * p[:, 1]         # omega x p_i
        v[:, 1] = wz * p[:, 0] - wx * p[:, 2]
        v[:, 2] = wx * p[:, 1] - wy * p[:, 0]
        v += feet_vel_mps
        self.v_body_mps[:] = -v[st].mean(axis=0)
        zw = self.p_feet_m[st] @ R[2]           # world z of each stance foot
        self.height_m = -float(zw.mean())
        self.hdot_mps = float(R[2] @ self.v_body_mps)
        if not self._primed:
            self.v_filt_mps[:] = self.v_body_mps
            self._primed = True
        else:
            self.v_filt_mps += self.alpha * (self.v_body_mps - self.v_filt_mps)


class BalanceLaw:
    """The virtual-model balance law (module docstring): gains ``kp_height_Npm``,
    ``kd_height_Nspm``, ``kp_att_Nmprad``, ``kd_att_Nmsprad``, ``kp_speed_Nspm`` (0: no speed
    term), the height reference ``height_m`` and the per-leg force bound ``max_force_N``."""

    def __init__(self, kp_height_Npm: float, kd_height_Nspm: float, kp_att_Nmprad: float, kd_att_Nmsprad: float,
                 height_m: float, max_force_N: float, kp_speed_Nspm: float = 0.0):
        self.kp_h, self.kd_h = float(kp_height_Npm), float(kd_height_Nspm)
        self.kp_a, self.kd_a = float(kp_att_Nmprad), float(kd_att_Nmsprad)
        self.kp_v = float(kp_speed_Nspm)
        self.height_m = float(height_m)
        self.max_force_N = float(max_force_N)
        self.wrench = np.zeros(6)          # the last desired wrench, body frame [F; M]
        self.g = np.zeros((N_LEGS, 3))     # the ground forces that make it (on the trunk)
        self.f = np.zeros((N_LEGS, 3))     # the foot forces (on the ground) = -g, clipped

    def desired_wrench(self, est: StanceEstimator, R: np.ndarray, gyro_radps, v_cmd_mps: float = 0.0) -> np.ndarray:
        """``[F; M]`` (6,) in the body frame from the estimate (module docstring)."""
        Fw = np.zeros(3)
        if math.isfinite(est.height_m):
            Fw[2] = self.kp_h * (self.height_m - est.height_m) - self.kd_h * est.hdot_mps
        if self.kp_v > 0:
            hx, hy = float(R[0, 0]), float(R[1, 0])       # the trunk's heading (body x, horizontal)
            nrm = math.hypot(hx, hy)
            if nrm > 1e-9:
                Fw[0:2] += self.kp_v * (v_cmd_mps - est.v_body_mps[0]) * np.array([hx, hy]) / nrm
        w = np.asarray(gyro_radps, float)
        W = self.wrench
        W[:3] = R.T @ Fw
        W[3] = -self.kp_a * est.roll_rad - self.kd_a * w[0]
        W[4] = -self.kp_a * est.pitch_rad - self.kd_a * w[1]
        W[5] = 0.0
        return W

    def foot_forces(self, est: StanceEstimator, contact, R, gyro_radps, v_cmd_mps: float = 0.0) -> np.ndarray:
        """The foot forces ``f`` (4, 3) (on the ground, body frame, N) for ``J^T f``."""
        W = self.desired_wrench(est, R, gyro_radps, v_cmd_mps)
        distribute_wrench(W, est.p_feet_m, contact, out=self.g)
        np.negative(self.g, out=self.f)
        n = np.linalg.norm(self.f, axis=1)
        big = n > self.max_force_N
        if big.any():
            self.f[big] *= (self.max_force_N / n[big])[:, None]
        return self.f


class BalanceTask:
    """A task-force callable for :class:`~scitdog_cli.control.leg_controller.LegController`:
    the ``base`` task's forces (e.g. the gait's body-weight feed-forward) plus the balance
    law's, and the stance estimate updated every tick (the foot placement reads it).

    ``law`` None: estimate only (foot placement without balance). The balance acts at the ticks
    ``t_s`` with ``active(t_s)`` true (from the gait's start: the settled stand is the same with
    and without it). ``v_cmd()`` gives the commanded forward speed (for ``kp_speed``)."""

    def __init__(self, base, estimator: StanceEstimator, law: BalanceLaw | None, active=lambda t_s: True,
                 v_cmd=lambda: 0.0):
        self.base, self.est, self.law = base, estimator, law
        self.active, self.v_cmd = active, v_cmd
        self.f = np.zeros((N_LEGS, 3))

    def apply_protocol(self, protocol: dict) -> None:
        if hasattr(self.base, "apply_protocol"):
            self.base.apply_protocol(protocol)

    def __call__(self, t_s, contact, R=None, feet_m=None, feet_vel_mps=None, gyro_radps=None) -> np.ndarray:
        base = self.base(t_s, contact, R) if self.base is not None else None
        if base is None:
            self.f.fill(0.0)
        else:
            np.copyto(self.f, base)
        if feet_m is None or R is None:
            return self.f
        self.est.update(contact, R, feet_m, feet_vel_mps, gyro_radps)
        if self.law is not None and self.active(t_s) and self.est.n_stance:
            self.f += self.law.foot_forces(self.est, contact, R, gyro_radps, self.v_cmd())
        return self.f


def raibert_shift(v_mps: float, v_cmd_mps: float, t_stance_s: float, k_v_s: float, max_offset_m: float) -> float:
    """The shift of the touchdown point beyond the CPG's own (module docstring):
    ``clip((T_stance / 2 + k_v) (v - v_cmd), -max, max)`` (m)."""
    d = (0.5 * t_stance_s + k_v_s) * (v_mps - v_cmd_mps)
    return max(-max_offset_m, min(max_offset_m, d))


class RaibertPlacement:
    """A trajectory wrapper: ``inner`` (the gait trajectory: ``evaluate``, ``phase(t)`` -> (4,)
    or None before the gait, ``commanded_speed`` of its stage, ``cpg``) with the touchdown point
    shifted per leg by :func:`raibert_shift` of the estimator's filtered velocity (x and y;
    module docstring). Everything else of ``inner`` is passed through."""

    def __init__(self, inner, estimator: StanceEstimator, k_v_s: float, max_offset_m: float):
        self.inner, self.est = inner, estimator
        self.k_v_s, self.max_offset_m = float(k_v_s), float(max_offset_m)
        cpg = inner.cpg
        self.beta = float(cpg.duty_factor)
        self.t_stance_s = self.beta * float(cpg.period_s)
        self.t_swing_s = (1.0 - self.beta) * float(cpg.period_s)
        self.shift_m = np.zeros((N_LEGS, 2))      # the shift in use (held in stance)
        self._lo = np.zeros((N_LEGS, 2))          # the shift held through the last stance
        self._swing = np.zeros(N_LEGS, dtype=bool)

    def __getattr__(self, name):                   # started, start, cpg, t0, ... of the gait
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def v_cmd(self) -> float:
        """The commanded forward speed now (the CPG's current step length / (beta T))."""
        return float(self.inner.cpg.step_length_m) / self.t_stance_s

    def evaluate(self, t_s, pos, vel, acc):
        self.inner.evaluate(t_s, pos, vel, acc)
        ph = self.inner.phase(t_s)
        if ph is None:
            return
        v = self.est.v_filt_mps
        targets = (raibert_shift(float(v[0]), self.v_cmd(), self.t_stance_s, self.k_v_s, self.max_offset_m),
                   raibert_shift(float(v[1]), 0.0, self.t_stance_s, self.k_v_s, self.max_offset_m))
        Tsw = self.t_swing_s
        for i in range(N_LEGS):
            p = float(ph[i])
            if p < self.beta:                       # stance: hold the shift it landed with
                if self._swing[i]:
                    self._swing[i] = False
                    self._lo[i] = self.shift_m[i]
                pos[i, :2] += self._lo[i]
                self.shift_m[i] = self._lo[i]
                continue
            self._swing[i] = True
            s = (p - self.beta) / (1.0 - self.beta)
            u = 1.0 - s
            S = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
            dS = 30.0 * s * s * u * u / Tsw
            ddS = 60.0 * s * u * (1.0 - 2.0 * s) / (Tsw * Tsw)
            for a in range(2):
                d = targets[a] - self._lo[i, a]
                self.shift_m[i, a] = self._lo[i, a] + d * S
                pos[i, a] += self.shift_m[i, a]
                vel[i, a] += d * dS
                acc[i, a] += d * ddS
