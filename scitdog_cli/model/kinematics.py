"""Leg kinematics: hip span + the equivalent two-link leg (foot kept parallel to the thigh).

Conventions (docs/ARCHITECTURE.md): legs ``FL, FR, RL, RR``; joints ``span, swing, knee``;
body frame x forward, y left, z up; the span joint rotates about +x, swing and knee about +y;
``side = +1`` for left legs, ``-1`` for right legs. The foot position relative to the hip
(the span-axis origin on the trunk), in the body frame, is

    p = Rx(q0) @ ([0, side*d, 0] + Ry(q1) @ [0, 0, -l1] + Ry(q1 + q2) @ [0, 0, -l2])

with ``Ry(a) @ [0, 0, -l] = [-l sin a, 0, -l cos a]``. Writing the in-plane vector
``v = [-l1 s1 - l2 s12, side d, -l1 c1 - l2 c12]`` gives ``p = Rx(q0) v``.

The *radial* coordinate of a leg (paper Sec. 3.C, ``x^r``) is the distance from the swing
axis (after the span offset, the point ``o = Rx(q0) [0, side d, 0]``) to the foot:
``r = |p - o| = sqrt(l1^2 + l2^2 + 2 l1 l2 cos q2)``.

Every function is vectorised over the four legs: ``q`` is ``(4, 3)``, Cartesian arrays are
``(4, 3)``, Jacobians ``(4, 3, 3)`` with ``J[leg] = d p[leg] / d q[leg]``. Functions allocate
their (small) results unless ``out=`` is given; the hot path uses :class:`LegKinematics`,
which preallocates every buffer and computes FK, Jacobian, foot velocity and radial
coordinates of a whole cycle without allocating arrays.

The point kernel is generic: a point at ``a`` along the thigh direction and ``b`` along the
shank direction (``p = Rx(q0)([0, side d, 0] + a Ry(q1)[0,0,-1] + b Ry(q1+q2)[0,0,-1])``) has
the same formula with ``(l1, l2) -> (a, b)``; the foot is ``(a, b) = (l1, l2)``.
:mod:`scitdog_cli.model.leg_dynamics` uses the same kernel for the link centres of mass.

Each formula exists once, as a compiled one-leg kernel (issue 23; :func:`point_jac`,
:func:`point_acceleration_bias_leg`, :func:`inverse_kinematics_leg`, :func:`swing_origin_leg`,
:func:`radial_of_point_leg`, :func:`radial_leg`); the array functions are thin wrappers that
loop them over the legs, and the fused ticks call them directly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import LEGS, N_LEGS
from .kernel_cache import njit

__all__ = [
    "radial_coefficients",
    "LegGeometry",
    "LegKinematics",
    "foot_position",
    "foot_jacobian",
    "foot_velocity",
    "foot_acceleration_bias",
    "inverse_kinematics",
    "swing_origin",
    "radial",
    "radial_of_point",
    "dr_dq",
    "joint_velocity_from_foot",
    "joint_acceleration_from_foot",
    "point_jac",
    "point_into",
    "point_array",
    "point_acceleration_bias",
    "point_acceleration_bias_leg",
    "point_acceleration_bias_array",
    "inverse_kinematics_leg",
    "inverse_kinematics_array",
    "swing_origin_leg",
    "radial_of_point_leg",
    "solve3",
    "joint_references_leg",
    "radial_r",
    "radial_leg",
    "radial_array",
    "radial_of_knee",
    "radial_of_knee_array",
]

_SIDE = np.array([1.0, -1.0, 1.0, -1.0])  # FL, FR, RL, RR
_HIP_SIGN = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])  # (x, y) signs

# Rows of the trig buffer: sin/cos of q0, q1, q2 and q1 + q2.
S0, C0, _S1, _C1, _S2, _C2, _S12, _C12 = range(8)


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """Geometry of the four legs (m).

    ``hip_pos_m`` (4, 3): hip (span-axis origin) positions in the trunk frame, FL (+x, +y),
    FR (+x, -y), RL (-x, +y), RR (-x, -y), z = 0. ``side`` (4,): +1 left, -1 right.
    ``span_offset_m`` (d): lateral offset from the span axis to the swing/knee plane.
    """

    l1_m: float
    l2_m: float
    span_offset_m: float
    hip_pos_m: np.ndarray
    side: np.ndarray = field(default_factory=_SIDE.copy)  # FL, FR, RL, RR (read-only copy in __post_init__)

    def __post_init__(self):
        hip = _readonly(self.hip_pos_m)
        side = _readonly(self.side)
        if hip.shape != (N_LEGS, 3):
            raise ValueError(f"LegGeometry.hip_pos_m: expected shape (4, 3), got {hip.shape}")
        if side.shape != (N_LEGS,) or not np.all(np.abs(side) == 1.0):
            raise ValueError(f"LegGeometry.side: expected 4 entries of +1/-1, got {side}")
        if not (self.l1_m > 0 and self.l2_m > 0 and self.span_offset_m >= 0):
            raise ValueError("LegGeometry: expected l1_m > 0, l2_m > 0, span_offset_m >= 0, got "
                             f"{self.l1_m}, {self.l2_m}, {self.span_offset_m}")
        object.__setattr__(self, "hip_pos_m", hip)
        object.__setattr__(self, "side", side)
        object.__setattr__(self, "l1_m", float(self.l1_m))
        object.__setattr__(self, "l2_m", float(self.l2_m))
        object.__setattr__(self, "span_offset_m", float(self.span_offset_m))

    @classmethod
    def from_hip_offset(cls, l1_m: float, l2_m: float, span_offset_m: float, hip_offset_m) -> LegGeometry:
        """Hips at (+-x, +-y, 0) from ``hip_offset_m = [x, y]``, in the order FL FR RL RR."""
        xy = np.asarray(hip_offset_m, dtype=float)
        if xy.shape != (2,):
            raise ValueError(f"hip_offset_m: expected [x, y], got {hip_offset_m!r}")
        hip = np.zeros((N_LEGS, 3))
        hip[:, :2] = _HIP_SIGN * xy
        return cls(l1_m=l1_m, l2_m=l2_m, span_offset_m=span_offset_m, hip_pos_m=hip, side=_SIDE)

    @classmethod
    def from_robot(cls, robot) -> LegGeometry:
        """From the robot config (``robot.leg.l1_m``, ``robot.body.hip_offset_m``, ...)."""
        return cls.from_hip_offset(robot.leg.l1_m, robot.leg.l2_m, robot.body.span_offset_m,
                                   robot.body.hip_offset_m)

    @property
    def side_d_m(self) -> np.ndarray:
        """``side * d`` (4,): the signed lateral offset of each leg's swing plane."""
        return self.side * self.span_offset_m

    @property
    def r_min_m(self) -> float:
        return abs(self.l1_m - self.l2_m)

    @property
    def r_max_m(self) -> float:
        return self.l1_m + self.l2_m


# ----------------------------------------------------------------------------- kernels
def trig_full(q: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """Fill ``out`` (8, *batch) with sin/cos of q0, q1, q2 and q1 + q2; ``tmp`` is (*batch,)."""
    np.sin(q[..., 0], out=out[S0])
    np.cos(q[..., 0], out=out[C0])
    np.sin(q[..., 1], out=out[_S1])
    np.cos(q[..., 1], out=out[_C1])
    np.sin(q[..., 2], out=out[_S2])
    np.cos(q[..., 2], out=out[_C2])
    np.add(q[..., 1], q[..., 2], out=tmp)
    np.sin(tmp, out=out[_S12])
    np.cos(tmp, out=out[_C12])
    return out


def point_kernel(T, a, b, sd, pos, jac) -> None:
    """Position (and Jacobian) of the point ``(a, b)`` of every leg, written in place:
    :func:`point_jac` of each leg (:func:`point_array`).

    ``T`` (8, 4) trig rows (:func:`trig_full`), ``a``, ``b`` scalars, ``sd`` (4,) ``side d``,
    ``pos`` (4, 3), ``jac`` (4, 3, 3) or None.
    """
    sd2 = np.asarray(sd, dtype=float).reshape(N_LEGS, 1)
    jv = _NO_JAC if jac is None else jac[:, None]
    point_array(T, np.array([a], dtype=float), np.array([b], dtype=float), sd2, pos[:, None, :], jv, jac is not None)


def radial_coefficients(l1: float, l2: float) -> tuple[float, float, float]:
    """The constants of :func:`radial_r` / :func:`radial_leg` for links ``l1``, ``l2`` (m):
    ``(c_r2, c_r0, c_rd) = (2 l1 l2, l1^2 + l2^2, -l1 l2)``, so ``r^2 = c_r2 cos q2 + c_r0``."""
    return 2.0 * l1 * l2, l1 * l1 + l2 * l2, -l1 * l2


def radial_kernel(T, dq2, l1, l2, r, rdot) -> None:
    """:func:`radial_leg` of every leg from the trig rows ``T``, in place (``rdot`` None: ``r``
    only; then ``dq2`` is ignored)."""
    w2 = _ZERO4 if rdot is None else dq2
    radial_array(T[_C2], T[_S2], w2, *radial_coefficients(l1, l2), rdot is not None, r,
                 _scratch4() if rdot is None else rdot)


def radial_of_point_kernel(p, pdot, s0, c0, dq0, sd, r, rdot) -> None:
    """:func:`radial_of_point_leg` of every leg, in place (``pdot`` None: a fixed point; ``rdot``
    None: ``r`` only)."""
    radial_of_point_array(p, _ZERO43 if pdot is None else pdot, s0, c0, dq0, sd, r,
                          _scratch4() if rdot is None else rdot)


_NO_JAC = np.zeros((N_LEGS, 1, 3, 3))
_ZERO4 = np.zeros(N_LEGS)
_ZERO43 = np.zeros((N_LEGS, 3))


def _scratch4() -> np.ndarray:
    return np.empty(N_LEGS)


# ----------------------------------------------------------------------------- helpers
def as_q(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape == (3 * N_LEGS,):
        q = q.reshape(N_LEGS, 3)
    if q.shape != (N_LEGS, 3):
        raise ValueError(f"expected joint angles of shape (4, 3) or (12,), got {q.shape}")
    return q


def as_cart(p, name="p") -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape != (N_LEGS, 3):
        raise ValueError(f"expected {name} of shape (4, 3), got {p.shape}")
    return p


def _trig_of(q: np.ndarray) -> np.ndarray:
    T = np.empty((8,) + q.shape[:-1])
    return trig_full(q, T, np.empty(q.shape[:-1]))


# ----------------------------------------------------------------------------- public API
# Thin wrappers: each computes with the compiled kernels below (one leg at a time), so the
# array functions and the fused ticks (control/outer_tick.py, backends/sim/) evaluate the same
# formulas in the same order.

def foot_position(q, geom: LegGeometry, out=None) -> np.ndarray:
    """Foot positions (4, 3) relative to each hip, body frame (ARCHITECTURE.md formula;
    :func:`point_jac` of each leg)."""
    q = as_q(q)
    out = np.empty((N_LEGS, 3)) if out is None else out
    point_kernel(_trig_of(q), geom.l1_m, geom.l2_m, geom.side_d_m, out, None)
    return out


def foot_jacobian(q, geom: LegGeometry, out=None) -> np.ndarray:
    """Analytic foot Jacobian (4, 3, 3): ``J[leg, i, j] = d p_i / d q_j`` (:func:`point_jac`)."""
    q = as_q(q)
    out = np.empty((N_LEGS, 3, 3)) if out is None else out
    point_kernel(_trig_of(q), geom.l1_m, geom.l2_m, geom.side_d_m, np.empty((N_LEGS, 3)), out)
    return out


def foot_velocity(q, dq, geom: LegGeometry, out=None) -> np.ndarray:
    """Foot velocities (4, 3): ``J(q) dq``."""
    J = foot_jacobian(q, geom)
    out = np.empty((N_LEGS, 3)) if out is None else out
    np.matmul(J, as_q(dq)[..., None], out=out[..., None])
    return out


def point_acceleration_bias(q, dq, a, b, sd) -> np.ndarray:
    """``Jdot(q, dq) dq`` of the point ``(a, b)``: its acceleration when ``ddq = 0``
    (:func:`point_acceleration_bias_leg` of each point).

    ``q``, ``dq`` (*batch, 3); ``a``, ``b``, ``sd`` broadcast to *batch; returns (*batch, 3).
    """
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    batch = np.broadcast_shapes(q.shape[:-1], dq.shape[:-1], np.shape(a), np.shape(b), np.shape(sd))

    def flat(x, tail=()):
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), batch + tail)).reshape((-1,) + tail)

    out = np.empty(batch + (3,))
    point_acceleration_bias_array(flat(q, (3,)), flat(dq, (3,)), flat(a), flat(b), flat(sd), out.reshape(-1, 3))
    return out


def foot_acceleration_bias(q, dq, geom: LegGeometry) -> np.ndarray:
    """``Jdot(q, dq) dq`` (4, 3): the foot acceleration produced by joint velocities alone."""
    return point_acceleration_bias(as_q(q), as_q(dq), geom.l1_m, geom.l2_m, geom.side_d_m)


def inverse_kinematics(p, geom: LegGeometry) -> np.ndarray:
    """Closed-form inverse kinematics: joint angles (4, 3) that put each foot at ``p`` (4, 3)
    (:func:`inverse_kinematics_leg` of each leg; its docstring gives the branch and formulas).

    Raises ValueError naming the leg when a target is out of reach: first a target that is not
    finite or closer to the span axis than ``d`` (in leg order), then one outside the radial
    range ``[|l1 - l2|, l1 + l2]``.
    """
    p = as_cart(p)
    q = np.empty((N_LEGS, 3))
    status = np.zeros(N_LEGS, dtype=np.int64)
    x = np.zeros(N_LEGS)
    inverse_kinematics_array(geom.l1_m, geom.l2_m, geom.span_offset_m, np.ascontiguousarray(geom.side),
                             np.ascontiguousarray(p), q, status, x)
    if status.any():
        d = geom.span_offset_m
        for i in range(N_LEGS):       # the per-leg checks only name the culprit
            if status[i] == IK_NOT_FINITE:
                raise ValueError(f"inverse_kinematics: leg {LEGS[i]}: target {p[i].tolist()} is not finite")
            if status[i] == IK_INSIDE_SPAN:
                raise ValueError(f"inverse_kinematics: leg {LEGS[i]}: target {p[i].tolist()} m is closer to the "
                                 f"span axis ({x[i]:.4f} m) than the span offset d = {d:.4f} m: unreachable")
        for i in range(N_LEGS):
            if status[i] == IK_OUT_OF_REACH:
                raise ValueError(f"inverse_kinematics: leg {LEGS[i]}: target {p[i].tolist()} m is at radial distance "
                                 f"{x[i]:.4f} m from the swing axis, outside the reachable "
                                 f"[{geom.r_min_m:.4f}, {geom.r_max_m:.4f}] m")
    return q


def swing_origin(q0, geom: LegGeometry, out=None) -> np.ndarray:
    """Point on each leg's swing axis (4, 3): ``Rx(q0) @ [0, side d, 0]`` relative to the hip
    (:func:`swing_origin_leg`)."""
    q0 = np.asarray(q0, dtype=float).reshape(N_LEGS)
    out = np.empty((N_LEGS, 3)) if out is None else out
    swing_origin_array(np.sin(q0), np.cos(q0), np.ascontiguousarray(geom.side_d_m), out)
    return out


def radial(q, dq, geom: LegGeometry):
    """Radial coordinate ``r`` (4,) (swing axis to foot) and its rate ``rdot`` (4,) (paper
    Sec. 3.C ``x^r``; :func:`radial_leg`).

    ``r = sqrt(l1^2 + l2^2 + 2 l1 l2 cos q2)`` (depends on the knee only),
    ``rdot = -l1 l2 sin(q2) dq2 / r``. ``dq`` may be None (then ``rdot`` is None).
    """
    q = as_q(q)
    T = _trig_of(q)
    r = np.empty(N_LEGS)
    rdot = None if dq is None else np.empty(N_LEGS)
    radial_kernel(T, None if dq is None else np.ascontiguousarray(as_q(dq)[:, 2]), geom.l1_m, geom.l2_m, r, rdot)
    return r, rdot


def radial_of_point(p, pdot, q0, dq0, geom: LegGeometry):
    """Radial distance (4,) and rate (4,) of Cartesian points ``p`` (4, 3) moving at ``pdot``
    (:func:`radial_of_point_leg`).

    Distance from the swing origin ``o(q0) = Rx(q0) [0, side d, 0]`` (with span angle ``q0``
    (4,) moving at ``dq0``): ``r = |p - o|``, ``rdot = (p - o).(pdot - do/dt) / r``. For the
    foot itself this equals :func:`radial`; for a desired foot position it gives the desired
    radial coordinate ``x_des^r`` of paper eqs. (11)-(12). ``pdot`` may be None.
    """
    p = as_cart(p)
    q0 = np.asarray(q0, dtype=float).reshape(N_LEGS)
    r = np.empty(N_LEGS)
    if pdot is None:
        rdot, pdot_a, dq0_a = None, np.zeros((N_LEGS, 3)), np.zeros(N_LEGS)
    else:
        rdot = np.empty(N_LEGS)
        pdot_a = as_cart(pdot, "pdot")
        dq0_a = np.broadcast_to(np.asarray(dq0, dtype=float), (N_LEGS,)) if dq0 is not None else np.zeros(N_LEGS)
    radial_of_point_kernel(np.ascontiguousarray(p), np.ascontiguousarray(pdot_a), np.sin(q0), np.cos(q0),
                           np.ascontiguousarray(dq0_a), np.ascontiguousarray(geom.side_d_m), r, rdot)
    return r, rdot


def dr_dq(q, geom: LegGeometry, out=None) -> np.ndarray:
    """Gradient of the radial coordinate wrt the joints (4, 3), m/rad.

    Only the knee entry is non-zero: ``dr/dq2 = -l1 l2 sin(q2) / r`` (:func:`radial_leg`'s
    rate at ``dq2 = 1``).
    """
    q = as_q(q)
    out = np.zeros((N_LEGS, 3)) if out is None else out
    out[:, :2] = 0.0
    _, g = radial(q, _UNIT_KNEE_RATE, geom)
    out[:, 2] = g
    return out


_UNIT_KNEE_RATE = np.array([[0.0, 0.0, 1.0]] * N_LEGS)


def joint_velocity_from_foot(q, pdot, geom: LegGeometry) -> np.ndarray:
    """Joint velocities (4, 3) that move the feet at ``pdot`` (4, 3): ``dq = J^-1 pdot``.

    Raises numpy.linalg.LinAlgError at a singular pose (knee fully extended).
    """
    J = foot_jacobian(q, geom)
    return np.linalg.solve(J, as_cart(pdot, "pdot")[..., None])[..., 0]


def joint_acceleration_from_foot(q, dq, pddot, geom: LegGeometry) -> np.ndarray:
    """Joint accelerations (4, 3) for foot accelerations ``pddot``: ``J^-1 (pddot - Jdot dq)``.

    Used to turn the CPG's planned foot acceleration into ``alpha_ref`` (paper Fig. 3).
    """
    J = foot_jacobian(q, geom)
    rhs = as_cart(pddot, "pddot") - foot_acceleration_bias(q, dq, geom)
    return np.linalg.solve(J, rhs[..., None])[..., 0]


class LegKinematics:
    """Allocation-free per-cycle kinematics of the four legs.

    ``update(q, dq)`` fills the public arrays ``p`` (4, 3) foot positions, ``J`` (4, 3, 3),
    ``pdot`` (4, 3) = J dq, ``r``, ``rdot`` (4,) radial coordinate and rate, and the trig
    rows used by :meth:`radial_of_point`. Same kernels as the functions above.
    """

    def __init__(self, geom: LegGeometry):
        self.geom = geom
        self._sd = np.array(geom.side_d_m)
        self.q = np.zeros((N_LEGS, 3))
        self.dq = np.zeros((N_LEGS, 3))
        self.p = np.zeros((N_LEGS, 3))
        self.J = np.zeros((N_LEGS, 3, 3))
        self.pdot = np.zeros((N_LEGS, 3))
        self.r = np.zeros(N_LEGS)
        self.rdot = np.zeros(N_LEGS)
        self._T = np.zeros((8, N_LEGS))
        self.trig = self._T             # the trig rows of the last update (S0, C0, ...): read-only use
        self._tmp = np.zeros(N_LEGS)
        self._pdot_col = self.pdot[..., None]
        self._dq_col = self.dq[..., None]
        # the point kernel's (4, 1) batch: views of the buffers above
        self._pargs = (self._T, np.array([geom.l1_m]), np.array([geom.l2_m]), self._sd[:, None],
                       self.p[:, None, :], self.J[:, None], True)
        self._rargs = (self._T[_C2], self._T[_S2], self.dq[:, 2], *radial_coefficients(geom.l1_m, geom.l2_m), True,
                       self.r, self.rdot)

    def update(self, q, dq) -> None:
        """Compute FK, Jacobian, foot velocity and radial coordinates for ``q``, ``dq`` (4, 3)."""
        np.copyto(self.q, np.reshape(q, (N_LEGS, 3)))
        np.copyto(self.dq, np.reshape(dq, (N_LEGS, 3)))
        trig_full(self.q, self._T, self._tmp)
        point_array(*self._pargs)
        np.matmul(self.J, self._dq_col, out=self._pdot_col)
        radial_array(*self._rargs)

    def radial_of_point(self, p, pdot, r_out, rdot_out) -> None:
        """:func:`radial_of_point` of targets ``p``, ``pdot`` at the current span angle/rate."""
        radial_of_point_kernel(p, pdot, self._T[S0], self._T[C0], self.dq[:, 0], self._sd, r_out, rdot_out)


def radial_of_knee(q_knee, geom: LegGeometry, out) -> np.ndarray:
    """:func:`radial`'s ``r`` (4,) from the knee angles alone (``q_knee`` (4,), any strides),
    into ``out``, through :func:`radial_of_knee_array` (no allocation)."""
    c_r2, c_r0, _ = radial_coefficients(geom.l1_m, geom.l2_m)
    radial_of_knee_array(np.asarray(q_knee, dtype=float), c_r2, c_r0, out)
    return out


class JointReferences:
    """Joint references ``q, dq, alpha`` (4, 3) of foot targets ``p, pdot, pddot`` (4, 3).

    :func:`inverse_kinematics`, then :func:`joint_velocity_from_foot` and
    :func:`joint_acceleration_from_foot`, with one trig evaluation and one Jacobian shared by
    both solves; ``Jdot dq`` is :func:`point_acceleration_bias_array` of the foot (the kernel
    of :func:`foot_acceleration_bias`: bit-for-bit equal results), into preallocated buffers
    except for the IK itself.
    """

    def __init__(self, geom: LegGeometry):
        self.geom = geom
        self._sd = np.array(geom.side_d_m)
        self.J = np.zeros((N_LEGS, 3, 3))
        self._T = np.zeros((8, N_LEGS))
        self._tmp = np.zeros(N_LEGS)
        self._pos = np.zeros((N_LEGS, 3))
        self._l1 = np.full(N_LEGS, geom.l1_m)
        self._l2 = np.full(N_LEGS, geom.l2_m)
        self._bias = np.zeros((N_LEGS, 3))
        self._rhs = np.zeros((N_LEGS, 3))

    def compute(self, p, pdot, pddot):
        """``(q, dq, alpha)``: new arrays (the caller may keep them). Raises like the functions."""
        g = self.geom
        q = inverse_kinematics(p, g)
        T = self._T
        trig_full(q, T, self._tmp)
        J = self.J
        point_kernel(T, g.l1_m, g.l2_m, self._sd, self._pos, J)
        dq = np.linalg.solve(J, as_cart(pdot, "pdot")[..., None])[..., 0]
        point_acceleration_bias_array(q, dq, self._l1, self._l2, self._sd, self._bias)
        np.subtract(as_cart(pddot, "pddot"), self._bias, out=self._rhs)
        alpha = np.linalg.solve(J, self._rhs[..., None])[..., 0]
        return q, dq, alpha


# ----------------------------------------------------------------------------- compiled kernels
# One leg at a time, scalar arithmetic in a fixed order (numba, fastmath off): each formula of
# this module exists once, here; the array functions above, the fused outer tick
# (control/outer_tick.py), the leg model (model/leg_dynamics.py), the contact estimate and the
# recorder all call these.

#: :func:`inverse_kinematics_leg`'s status codes
IK_OK, IK_NOT_FINITE, IK_INSIDE_SPAN, IK_OUT_OF_REACH = 0, 1, 2, 3


@njit
def point_jac(s0, c0, s1, c1, s12, c12, a, b, sd):
    """The point ``(a, b)`` of one leg (module docstring) and its Jacobian: with
    ``v = [-a s1 - b s12, sd, -a c1 - b c12]``, ``p = [v0, c0 sd - s0 v2, s0 sd + c0 v2]``;
    ``dp/dq0 = [0, -p_z, p_y]``, ``dp/dq1 = Rx(q0) [v2, 0, -v0]``,
    ``dp/dq2 = Rx(q0) [-b c12, 0, b s12]`` (``Rx(q0) [x, 0, z] = [x, -s0 z, c0 z]``).
    Returns (px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22) (the (0, 0) entry is 0)."""
    as1 = s1 * a
    ac1 = c1 * a
    bs12 = s12 * b
    bc12 = c12 * b
    v0 = -(as1 + bs12)
    v2 = -(ac1 + bc12)
    sd0 = s0 * sd
    sd1 = c0 * sd
    py = sd1 - s0 * v2
    pz = sd0 + c0 * v2
    return v0, py, pz, -pz, py, v2, s0 * v0, -(c0 * v0), -bc12, -(s0 * bs12), c0 * bs12


@njit
def point_array(T, a, b, sd, pos, jac, with_jac):
    """:func:`point_jac` of every leg ``l`` and point ``c``: ``T`` (8, L) trig rows
    (:func:`trig_full`), offsets ``a``, ``b`` (C,), ``sd`` (L, C), into ``pos`` (L, C, 3) and,
    with ``with_jac``, ``jac`` (L, C, 3, 3)."""
    for l in range(pos.shape[0]):
        s0 = T[S0, l]
        c0 = T[C0, l]
        s1 = T[_S1, l]
        c1 = T[_C1, l]
        s12 = T[_S12, l]
        c12 = T[_C12, l]
        for c in range(pos.shape[1]):
            point_into(pos, jac, l, c, s0, c0, s1, c1, s12, c12, a[c], b[c], sd[l, c], with_jac)


@njit
def point_into(pos, jac, l, c, s0, c0, s1, c1, s12, c12, a, b, sd, with_jac):
    """:func:`point_jac` of point ``c`` of leg ``l``, stored into ``pos[l, c]`` (3,) and, with
    ``with_jac``, ``jac[l, c]`` (3, 3)."""
    px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = point_jac(s0, c0, s1, c1, s12, c12, a, b, sd)
    pos[l, c, 0] = px
    pos[l, c, 1] = py
    pos[l, c, 2] = pz
    if with_jac:
        jac[l, c, 0, 0] = 0.0
        jac[l, c, 0, 1] = j01
        jac[l, c, 0, 2] = j02
        jac[l, c, 1, 0] = j10
        jac[l, c, 1, 1] = j11
        jac[l, c, 1, 2] = j12
        jac[l, c, 2, 0] = j20
        jac[l, c, 2, 1] = j21
        jac[l, c, 2, 2] = j22


@njit
def point_acceleration_bias_leg(s0, c0, s1, c1, s12, c12, w0, w1, w2, a, b, sd):
    """``Jdot(q, dq) dq`` of the point ``(a, b)`` of one leg: its acceleration when ``ddq = 0``.

    With ``p = Rx(q0) v``, ``Rx' = Rx S`` (S the cross-product matrix of +x):
    ``pddot = Rx(q0) [vddot + 2 dq0 S vdot + dq0^2 S^2 v]``, ``w12 = w1 + w2``,
    ``vdot = [-a c1 w1 - b c12 w12, 0, a s1 w1 + b s12 w12]``,
    ``vddot = [a s1 w1^2 + b s12 w12^2, 0, a c1 w1^2 + b c12 w12^2]``; so
    ``u = [a s1 w1^2 + b s12 w12^2, -2 w0 vdot_z - w0^2 sd, a c1 w1^2 + b c12 w12^2 - w0^2 v_z]``
    and the result is ``[u0, c0 u1 - s0 u2, s0 u1 + c0 u2]`` (3 values)."""
    as1 = s1 * a
    ac1 = c1 * a
    bs12 = s12 * b
    bc12 = c12 * b
    w12 = w1 + w2
    w1s = w1 * w1
    w12s = w12 * w12
    w0s = w0 * w0
    m2w0 = w0 * -2.0
    v2 = -(ac1 + bc12)
    vd2 = as1 * w1 + bs12 * w12
    u0 = as1 * w1s + bs12 * w12s
    r1 = ac1 * w1s + bc12 * w12s
    u1 = m2w0 * vd2 - w0s * sd
    u2 = r1 - w0s * v2
    return u0, c0 * u1 - s0 * u2, s0 * u1 + c0 * u2


@njit
def point_acceleration_bias_array(q, dq, a, b, sd, out):
    """:func:`point_acceleration_bias_leg` of every row: ``q``, ``dq``, ``out`` (n, 3), ``a``,
    ``b``, ``sd`` (n,)."""
    for i in range(out.shape[0]):
        q12 = q[i, 1] + q[i, 2]
        x0, x1, x2 = point_acceleration_bias_leg(math.sin(q[i, 0]), math.cos(q[i, 0]), math.sin(q[i, 1]),
                                                 math.cos(q[i, 1]), math.sin(q12), math.cos(q12),
                                                 dq[i, 0], dq[i, 1], dq[i, 2], a[i], b[i], sd[i])
        out[i, 0] = x0
        out[i, 1] = x1
        out[i, 2] = x2


@njit
def mod2pi(x):
    """``np.mod(x, 2 pi)``: Python's float ``%`` (fmod, then the divisor's sign), as numpy's."""
    return x % (2.0 * math.pi)


@njit
def inverse_kinematics_leg(l1, l2, d, side, p0, p1, p2):
    """Closed-form inverse kinematics of one leg: the joint angles that put its foot at ``p``.

    Branch: knee ``q2 <= 0`` (bent backward, as in the standing pose) and the foot below the
    swing axis in the leg plane (``v_z < 0``; the other span solution flips the leg over).
    Span: with ``rho = |(p_y, p_z)| >= d`` and ``phi = atan2(p_z, p_y)``,
    ``q0 = phi + acos(side d / rho)`` (wrapped to [-pi, pi)); then ``v = Rx(q0)^T p``,
    ``cos q2 = (r^2 - l1^2 - l2^2) / (2 l1 l2)`` with ``r^2 = v_x^2 + v_z^2``, and
    ``q1 = atan2(-v_x, -v_z) - atan2(l2 sin q2, l1 + l2 cos q2)`` (wrapped likewise).
    Returns ``(status, q0, q1, q2, x)``: status :data:`IK_OK`, or :data:`IK_NOT_FINITE`,
    :data:`IK_INSIDE_SPAN` (``x = rho``), :data:`IK_OUT_OF_REACH` (``x = r``: the radial
    distance outside ``[|l1 - l2|, l1 + l2]``), with zero angles."""
    if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
        return IK_NOT_FINITE, 0.0, 0.0, 0.0, 0.0
    rho = math.hypot(p1, p2)
    if rho < d - 1e-12 or rho != rho:
        return IK_INSIDE_SPAN, 0.0, 0.0, 0.0, rho
    rr = rho if rho >= 1e-300 else 1e-300
    cphi = side * d / rr
    if cphi > 1.0:
        cphi = 1.0
    if cphi < -1.0:
        cphi = -1.0
    q0 = math.atan2(p2, p1) + math.acos(cphi)
    q0 = mod2pi(q0 + math.pi) - math.pi
    s0 = math.sin(q0)
    c0 = math.cos(q0)
    vx = p0
    vz = -s0 * p1 + c0 * p2
    r2 = vx * vx + vz * vz
    c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not (c2 >= -1.0 - 1e-9 and c2 <= 1.0 + 1e-9):
        return IK_OUT_OF_REACH, 0.0, 0.0, 0.0, math.sqrt(r2)
    cc = c2
    if cc > 1.0:
        cc = 1.0
    if cc < -1.0:
        cc = -1.0
    q2 = -math.acos(cc)
    q1 = math.atan2(-vx, -vz) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    q1 = mod2pi(q1 + math.pi) - math.pi
    return IK_OK, q0, q1, q2, 0.0


@njit
def inverse_kinematics_array(l1, l2, d, side, p, q, status, x):
    """:func:`inverse_kinematics_leg` of every leg (``side`` (L,), ``p``, ``q`` (L, 3)) into
    ``q``, ``status`` and ``x`` (L,)."""
    for l in range(p.shape[0]):
        st, q0, q1, q2, xx = inverse_kinematics_leg(l1, l2, d, side[l], p[l, 0], p[l, 1], p[l, 2])
        status[l] = st
        q[l, 0] = q0
        q[l, 1] = q1
        q[l, 2] = q2
        x[l] = xx


@njit
def solve3(A, ao, S, so, b0, b1, b2):
    """``J^-1 b`` for the 3x3 row-major ``J = A[ao:ao + 9]``, by Gaussian elimination with
    partial pivoting (LAPACK ``dgesv``'s algorithm for n = 3: ``numpy.linalg.solve``), in the
    scratch ``S[so:so + 12]``. Returns (ok, x0, x1, x2); ok is False for an exactly singular
    matrix (numpy raises LinAlgError)."""
    for i in range(3):
        for j in range(3):
            S[so + 4 * i + j] = A[ao + 3 * i + j]
    S[so + 3] = b0
    S[so + 7] = b1
    S[so + 11] = b2
    for k in range(3):
        p = k
        m = abs(S[so + 4 * k + k])
        for i in range(k + 1, 3):
            v = abs(S[so + 4 * i + k])
            if v > m:
                m = v
                p = i
        if S[so + 4 * p + k] == 0.0:
            return False, 0.0, 0.0, 0.0
        if p != k:
            for j in range(4):
                t = S[so + 4 * k + j]
                S[so + 4 * k + j] = S[so + 4 * p + j]
                S[so + 4 * p + j] = t
        inv = 1.0 / S[so + 4 * k + k]
        for i in range(k + 1, 3):
            f = S[so + 4 * i + k] * inv
            for j in range(k + 1, 4):
                S[so + 4 * i + j] = S[so + 4 * i + j] - f * S[so + 4 * k + j]
    x2 = S[so + 11] / S[so + 10]
    x1 = (S[so + 7] - S[so + 6] * x2) / S[so + 5]
    x0 = (S[so + 3] - S[so + 1] * x1 - S[so + 2] * x2) / S[so + 0]
    return True, x0, x1, x2




@njit
def joint_references_leg(l1, l2, d, side, sd, p0, p1, p2, v0, v1, v2, a0, a1, a2, S, jo, so):
    """Joint references of one leg from its foot target (:class:`JointReferences`):
    :func:`inverse_kinematics_leg`, ``dq = J^-1 pdot`` and ``alpha = J^-1 (pddot - Jdot dq)``
    with :func:`point_jac`'s ``J`` and :func:`point_acceleration_bias_leg`'s ``Jdot dq``:
    ``(ok, q0, q1, q2, w0, w1, w2, al0, al1, al2)``; ok is False where the array functions
    raise (unreachable target, singular leg). ``p``, ``v``, ``a``: target position, velocity,
    acceleration; ``d`` the span offset, ``sd`` ``side d``; ``S[jo:jo + 9]`` receives the
    Jacobian, ``S[so:so + 12]`` scratch."""
    bad = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    st, q0, q1, q2, _x = inverse_kinematics_leg(l1, l2, d, side, p0, p1, p2)
    if st != IK_OK:
        return bad
    # Jacobian at q (trig_full + point_array of the foot)
    s0 = math.sin(q0)
    c0 = math.cos(q0)
    s1 = math.sin(q1)
    c1 = math.cos(q1)
    q12 = q1 + q2
    s12 = math.sin(q12)
    c12 = math.cos(q12)
    px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = point_jac(s0, c0, s1, c1, s12, c12, l1, l2, sd)
    S[jo + 0] = 0.0
    S[jo + 1] = j01
    S[jo + 2] = j02
    S[jo + 3] = j10
    S[jo + 4] = j11
    S[jo + 5] = j12
    S[jo + 6] = j20
    S[jo + 7] = j21
    S[jo + 8] = j22
    ok, w0, w1, w2 = solve3(S, jo, S, so, v0, v1, v2)
    if not ok:
        return bad
    bias0, bias1, bias2 = point_acceleration_bias_leg(s0, c0, s1, c1, s12, c12, w0, w1, w2, l1, l2, sd)
    ok, al0, al1, al2 = solve3(S, jo, S, so, a0 - bias0, a1 - bias1, a2 - bias2)
    if not ok:
        return bad
    return True, q0, q1, q2, w0, w1, w2, al0, al1, al2


@njit
def swing_origin_leg(s0, c0, sd):
    """The swing origin of one leg, ``o = Rx(q0) [0, side d, 0] = [0, c0 sd, s0 sd]``."""
    return 0.0, c0 * sd, s0 * sd


@njit
def swing_origin_array(s0, c0, sd, out):
    """:func:`swing_origin_leg` of every leg into ``out`` (L, 3)."""
    for l in range(out.shape[0]):
        o0, o1, o2 = swing_origin_leg(s0[l], c0[l], sd[l])
        out[l, 0] = o0
        out[l, 1] = o1
        out[l, 2] = o2


@njit
def radial_of_point_leg(x0, x1, x2, v0, v1, v2, s0, c0, sd, w0):
    """Radial coordinate (paper Sec. 3.C ``x^r``; the desired one of paper eqs. (11)-(12)) of a
    point ``x`` moving at ``v``: its distance from the swing origin ``o`` (:func:`swing_origin_leg`)
    and the rate ``rdot = (x - o).(v - do/dt) / r``, ``do/dt = [0, -s0 sd, c0 sd] w0``
    (``w0`` the span rate): (r, rdot)."""
    _o0, o1, o2 = swing_origin_leg(s0, c0, sd)
    d0 = x0
    d1 = x1 - o1
    d2 = x2 - o2
    X0 = o2 * w0
    X1 = o1 * w0
    dd0 = v0
    dd1 = v1 + X0
    dd2 = v2 - X1
    rd = d0 * dd0 + d1 * dd1 + d2 * dd2
    r = d0 * d0 + d1 * d1 + d2 * d2
    r = math.sqrt(r)
    return r, rd / r


@njit
def radial_of_point_array(p, pdot, s0, c0, dq0, sd, r, rdot):
    """:func:`radial_of_point_leg` of every leg (``p``, ``pdot`` (L, 3); ``s0``, ``c0``, ``dq0``,
    ``sd`` (L,)) into ``r``, ``rdot``."""
    for l in range(r.shape[0]):
        rr, rd = radial_of_point_leg(p[l, 0], p[l, 1], p[l, 2], pdot[l, 0], pdot[l, 1], pdot[l, 2],
                                     s0[l], c0[l], sd[l], dq0[l])
        r[l] = rr
        rdot[l] = rd


@njit
def radial_r(c2, c_r2, c_r0):
    """The radial coordinate ``r = sqrt(max(cos(q2) 2 l1 l2 + l1^2 + l2^2, 0))`` (:func:`radial`;
    ``c_r2 = 2 l1 l2``, ``c_r0 = l1^2 + l2^2``; ``c2 = cos q2``)."""
    rr = c2 * c_r2
    rr = rr + c_r0
    if rr < 0.0:                    # np.maximum(r, 0.0), NaN propagating
        rr = 0.0
    return math.sqrt(rr)


@njit
def radial_leg(c2, s2, w2, c_r2, c_r0, c_rd):
    """:func:`radial_r` and its rate ``rdot = -l1 l2 s2 dq2 / r`` (``c_rd = -l1 l2``): (r, rdot)."""
    rr = radial_r(c2, c_r2, c_r0)
    rd = s2 * c_rd
    rd = rd * w2
    return rr, rd / rr


@njit
def radial_of_knee_array(q_knee, c_r2, c_r0, out):
    """:func:`radial_r` of each knee angle ``q_knee`` into ``out``."""
    for l in range(out.shape[0]):
        out[l] = radial_r(math.cos(q_knee[l]), c_r2, c_r0)


@njit
def radial_array(c2, s2, w2, c_r2, c_r0, c_rd, with_rate, r, rdot):
    """:func:`radial_leg` of every leg from the knee's ``cos``, ``sin`` and rate (L,) into ``r``
    and, with ``with_rate``, ``rdot`` (else :func:`radial_r` only)."""
    for l in range(r.shape[0]):
        if with_rate:
            rr, rd = radial_leg(c2[l], s2[l], w2[l], c_r2, c_r0, c_rd)
            r[l] = rr
            rdot[l] = rd
        else:
            r[l] = radial_r(c2[l], c_r2, c_r0)
