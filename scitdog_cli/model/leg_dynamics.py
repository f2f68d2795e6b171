"""Point-mass leg model for the feed-forward's gravity and Coriolis terms (paper eq. (7)).

Paper eq. (7): ``tau_alpha = (J_m + J_l) alpha_ref + friction + tau_cor + tau_g``. The paper
does not say how ``tau_cor`` and ``tau_g`` are computed; we use a point-mass model of each
leg with four masses (robot config, ``robot.leg``):

* hip link (``hip_mass_kg``) at the swing origin ``Rx(q0) [0, side d, 0]`` (it carries the
  swing and knee motors and turns with the span joint only),
* thigh (``thigh_mass_kg``) at the middle of the real thigh, of length ``l_t = l1 - l_f``
  (``l_f = foot_length_m``),
* shank (``shank_mass_kg``) at the middle of the shank (length ``l2``), which starts at the knee,
* foot (``foot_mass_kg``) at the middle of the foot, which is parallel to the thigh and
  attached at the ankle (so the foot tip is at ``l_t + l_f = l1`` along the thigh direction and
  ``l2`` along the shank direction: the equivalent two-link leg).

Each mass sits at ``a`` along the thigh direction and ``b`` along the shank direction,
``(a, b) = (0, 0), (l_t/2, 0), (l_t, l2/2), (l_t + l_f/2, l2)``, so its position and Jacobian
come from the same kernel as the foot (:mod:`scitdog_cli.model.kinematics`).

Dynamics of the legs' own masses (hip fixed to the trunk): ``M(q) ddq + C(q, dq) dq = tau + Q_g``
with ``M = sum_k m_k J_k^T J_k``, ``Q_g = sum_k J_k^T m_k g``.

Not thread-safe: a model holds scratch buffers for the allocation-free gravity path; use one
model per thread.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import N_LEGS
from .kinematics import (LegGeometry, _as_cart, _as_q, _point_acceleration_bias, _point_kernel,
                         _trig_full, foot_jacobian)

__all__ = ["LegMassModel", "link_positions", "mass_matrix", "gravity_torque", "coriolis_torque",
           "body_weight_torque"]

_LINKS = ("hip", "thigh", "shank", "foot")


@dataclass(frozen=True, eq=False)
class LegMassModel:
    """Point masses of one leg (the same for all four legs).

    ``masses_kg`` (K,), and each mass's offsets ``a_m`` (K,) along the thigh direction and
    ``b_m`` (K,) along the shank direction from the swing origin (see module docstring).
    """

    geom: LegGeometry
    masses_kg: np.ndarray
    a_m: np.ndarray
    b_m: np.ndarray
    names: tuple = _LINKS

    def __post_init__(self):
        m = np.array(self.masses_kg, dtype=float)
        a = np.array(self.a_m, dtype=float)
        b = np.array(self.b_m, dtype=float)
        if not (m.ndim == 1 and m.shape == a.shape == b.shape and len(self.names) == m.size):
            raise ValueError("LegMassModel: masses_kg, a_m, b_m and names must have the same length")
        if np.any(m < 0) or not np.all(np.isfinite(m)):
            raise ValueError(f"LegMassModel: masses must be finite and >= 0, got {m}")
        for x in (m, a, b):
            x.setflags(write=False)
        object.__setattr__(self, "masses_kg", m)
        object.__setattr__(self, "a_m", a)
        object.__setattr__(self, "b_m", b)
        # scratch for the allocation-free gravity path (not fields)
        k = m.size
        object.__setattr__(self, "_sd", self.geom.side_d_m[:, None].copy())
        object.__setattr__(self, "_qbuf", np.zeros((N_LEGS, 1, 3)))
        object.__setattr__(self, "_T", np.zeros((8, N_LEGS, 1)))
        object.__setattr__(self, "_tmp", np.zeros((N_LEGS, 1)))
        object.__setattr__(self, "_w", np.zeros((3, N_LEGS, k)))
        object.__setattr__(self, "_pos", np.zeros((N_LEGS, k, 3)))
        object.__setattr__(self, "_jac", np.zeros((N_LEGS, k, 3, 3)))
        object.__setattr__(self, "_Jm", np.zeros((N_LEGS, 3, 3)))
        # the mass-weighted sum of the points is itself a point of the kernel (positions are
        # linear in a, b and side d): sum_k m_k p_k has (a, b, sd) = (sum m a, sum m b, sum m sd)
        object.__setattr__(self, "_ma", float(np.dot(m, a)))
        object.__setattr__(self, "_mb", float(np.dot(m, b)))
        object.__setattr__(self, "_msd", float(m.sum()) * self.geom.side_d_m)
        object.__setattr__(self, "_T4", np.zeros((8, N_LEGS)))
        object.__setattr__(self, "_tmp4", np.zeros(N_LEGS))
        object.__setattr__(self, "_w4", np.zeros((3, N_LEGS)))
        object.__setattr__(self, "_pos4", np.zeros((N_LEGS, 3)))
        object.__setattr__(self, "_m_rows", np.repeat(m, 3)[:, None].copy())  # (3K, 1)

    @classmethod
    def from_robot(cls, robot) -> "LegMassModel":
        geom = LegGeometry.from_robot(robot)
        leg = robot.leg
        lf = float(leg.foot_length_m)
        lt = geom.l1_m - lf
        if lt <= 0:
            raise ValueError(f"LegMassModel: foot_length_m {lf} must be shorter than l1_m {geom.l1_m}")
        l2 = geom.l2_m
        return cls(geom=geom,
                   masses_kg=[leg.hip_mass_kg, leg.thigh_mass_kg, leg.shank_mass_kg, leg.foot_mass_kg],
                   a_m=[0.0, lt / 2.0, lt, lt + lf / 2.0],
                   b_m=[0.0, 0.0, l2 / 2.0, l2])

    @property
    def leg_mass_kg(self) -> float:
        return float(self.masses_kg.sum())

    def _points(self, q, need_jac=True):
        """Positions (4, K, 3) and Jacobians (4, K, 3, 3) of every mass, into scratch buffers."""
        np.copyto(self._qbuf[:, 0, :], q)
        _trig_full(self._qbuf, self._T, self._tmp)
        _point_kernel(self._T, self.a_m, self.b_m, self._sd, self._pos,
                      self._jac if need_jac else None, self._w)
        return self._pos, self._jac


def link_positions(q, model: LegMassModel) -> np.ndarray:
    """Positions (4, K, 3) of the point masses relative to each hip, body frame (a copy)."""
    pos, _ = model._points(_as_q(q), need_jac=False)
    return pos.copy()


def mass_matrix(q, model: LegMassModel, out=None) -> np.ndarray:
    """Joint-space mass matrix (4, 3, 3) of the legs' point masses: ``M = sum_k m_k J_k^T J_k``."""
    _, J = model._points(_as_q(q))
    out = np.empty((N_LEGS, 3, 3)) if out is None else out
    Jr = J.reshape(N_LEGS, -1, 3)  # (4, 3K, 3): stacked rows of every point's Jacobian
    np.matmul(np.swapaxes(Jr, 1, 2), Jr * model._m_rows, out=out)
    return out


def gravity_torque(q, g_body, model: LegMassModel, out=None) -> np.ndarray:
    """Gravity term ``tau_g`` of paper eq. (7) (4, 3): ``-sum_k J_k^T m_k g``.

    ``g_body`` (3,) (or (4, 3)) is the gravity vector expressed in the body frame, e.g.
    ``R_world_body^T [0, 0, -9.81]``. Sign: this is the torque the motors must *add* to hold
    the legs' own weight, i.e. ``tau_motor = gravity_torque`` keeps a leg still
    (it is ``+dV/dq`` with ``V = -sum_k m_k g . p_k``). ``sum_k m_k J_k`` is computed as the
    Jacobian of the mass-weighted point ``sum_k m_k p_k`` (positions are linear in the offsets),
    one kernel call into preallocated buffers.
    """
    q = _as_q(q)
    Jm = model._Jm  # Jacobian of sum_k m_k p_k = sum_k m_k J_k, one kernel call
    _trig_full(q, model._T4, model._tmp4)
    _point_kernel(model._T4, model._ma, model._mb, model._msd, model._pos4, Jm, model._w4)
    out = np.empty((N_LEGS, 3)) if out is None else out
    g = np.asarray(g_body, dtype=float)
    if g.shape == (3,):
        np.matmul(g, Jm, out=out)
    elif g.shape == (N_LEGS, 3):
        np.einsum("li,lij->lj", g, Jm, out=out)
    else:
        raise ValueError(f"gravity_torque: g_body must be (3,) or (4, 3), got {g.shape}")
    np.negative(out, out=out)
    return out


def coriolis_torque(q, dq, model: LegMassModel, out=None) -> np.ndarray:
    """Coriolis/centrifugal term ``tau_cor = C(q, dq) dq`` of paper eq. (7) (4, 3).

    For point masses, Lagrange's equations with ``T = 1/2 sum_k m_k |J_k dq|^2`` give
    ``d/dt dT/d(dq) - dT/dq = M ddq + sum_k m_k J_k^T (Jdot_k dq)`` (the ``Jdot^T`` terms
    cancel because ``d(J dq)/dq = Jdot``). So ``C(q, dq) dq = sum_k m_k J_k^T (Jdot_k dq)``,
    which equals the Christoffel-symbol form ``c_i = sum_jk Gamma_ijk dq_j dq_k``,
    ``Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)/2`` of ``M = sum_k m_k J_k^T J_k``,
    and with ``C = sum_k m_k J_k^T Jdot_k`` the matrix ``Mdot - 2C`` is skew-symmetric.
    ``Jdot_k dq`` is analytic (:func:`kinematics._point_acceleration_bias`): no numerical
    differentiation. This is the torque the motors must add (``tau = M ddq + C dq - Q_g``).
    """
    q = _as_q(q)
    dq = _as_q(dq)
    _, J = model._points(q)
    acc = _point_acceleration_bias(q[:, None, :], dq[:, None, :], model.a_m, model.b_m, model._sd)
    out = np.empty((N_LEGS, 3)) if out is None else out
    acc *= model.masses_kg[:, None]
    np.matmul(acc.reshape(N_LEGS, 1, -1), J.reshape(N_LEGS, -1, 3), out=out[:, None, :])
    return out


def body_weight_torque(q, geom: LegGeometry, f_body, out=None) -> np.ndarray:
    """Joint torques (4, 3) for the feet to push on the ground with force ``f_body`` (4, 3).

    ``tau = J^T f``: ``f_body`` is the force each foot applies *to the ground* in the body frame
    (the ground pushes back with ``-f``), e.g. ``[0, 0, -m g / n_stance]`` to carry the trunk.
    Used by the feed-forward for the body weight and the impact experiment's push.
    """
    J = foot_jacobian(q, geom)
    f = _as_cart(f_body, "f_body")
    out = np.empty((N_LEGS, 3)) if out is None else out
    np.einsum("lij,li->lj", J, f, out=out)
    return out
