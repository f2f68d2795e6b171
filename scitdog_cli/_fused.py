"""Fused numba kernels: one compiled call per outer tick, per firmware tick and per period end.

These kernels are *compiled copies* of numpy code that lives, and stays the reference, in the
modules that own each equation. They exist only for speed (GitHub issue 14): the per-tick cost
of many small numpy calls and of Python between them. Nothing here is the definition of a
model; every block names its owner, and ``tests/test_kernels.py`` checks each block against its
owner on random inputs and whole runs against the numpy path (``SCITDOG_NO_NUMBA=1`` or the
classes' ``use_fused = False``).

Results agree with the numpy path to floating-point rounding: the elementwise operations are
the owners' operations in the owners' order (``fastmath=False``: no reassociation, no FMA
contraction), but small matrix products are summed here in index order where numpy hands them
to BLAS (``matmul``, ``einsum``, ``linalg.solve``), and ``tanh``, ``erf``, ``cosh``, ``expm1``
come from the C library instead of numpy's / scipy's own implementations.

Thread safety: every kernel is ``nogil=True`` and works only on the arrays it is given (no
module-level mutable state, no shared scratch); each controller / backend instance owns its
buffers, so instances can step in parallel threads.

Layouts (index constants below) are shared with the callers, which fill the parameter vectors
once at construction from the owners' public parameters.

Compile cache: ``cache=True`` keys each kernel on *this* file only. The kernels call
:func:`scitdog_cli._kernels.estimator_zoh`, ``firmware_tick``, ``winding_advance`` and
``contact_normal``; after editing one of those, touch this file (or delete the ``__pycache__``
``*.nbi``/``*.nbc`` files), else the cached fused code keeps the old version (the tests against
the numpy path would then fail).
"""
from __future__ import annotations

import math

import numpy as np

from . import _kernels

__all__ = ["AVAILABLE"]

AVAILABLE = _kernels.AVAILABLE
if AVAILABLE:
    import numba as _nb


def _njit(fn):
    return _nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")(fn) if AVAILABLE else fn


# =============================================================================================
# The outer loop (control/leg_controller.py: LegController.step)
# =============================================================================================
# Parameter vector P of the outer tick (float64); per-joint blocks are 12 long, per-leg 4.
P_L1, P_L2, P_D, P_CR2, P_CR0, P_CRD, P_MA, P_MB, P_G, P_EPS = range(10)
P_GRAV_FF, P_COUPLED, P_CLAMP_JOINT, P_TAU_MAX, P_KSPAN = range(10, 15)
P_ST_KIND, P_ST_0, P_ST_1, P_ST_2, P_ST_3 = range(15, 20)          # stiffness schedule
P_DA_KIND, P_DA_0, P_DA_1, P_DA_2, P_DA_3 = range(20, 25)          # damping schedule
P_USE_WC, P_USE_CAP = 25, 26
P_SIDE = 32            # (4,) side = +-1
P_SD = 36              # (4,) side * span offset
P_MSD = 40             # (4,) sum(m) side d: the mass-weighted point's offset
P_KW = 44              # (4,) radial wire stiffness (N/m)
P_CAP = 48             # (4,) cap of k_des with an unbounded schedule
P_JK = 52              # (4,) knee motor inertia (coupled drive)
P_MASS = 56            # (4,) link masses, hip thigh shank foot
P_AM = 60              # (4,) their offsets along the thigh
P_BM = 64              # (4,) and along the shank
P_JFF = 72             # (12,) J_m + J_l
P_CFM = 84             # (12,) motor Coulomb friction
P_CFL = 96             # (12,) load Coulomb friction
P_BMV = 108            # (12,) motor viscous friction
P_BLV = 120            # (12,) load viscous friction
P_SHIFT = 132          # (12,) the estimator's c_w / J_l
P_SIZE = 144

#: gain schedule kinds (control/gains.py classes)
SCHED_CONSTANT, SCHED_SECH, SCHED_ERF, SCHED_EXP = 0, 1, 2, 3

# Offsets into the /outer row (the caller passes OUTER_SLICES starts in this order)
(O_T, O_XDES, O_X, O_XDDES, O_XD, O_RDES, O_R, O_ER, O_EDR, O_KVS, O_KD, O_QREF, O_DQREF, O_AREF,
 O_QM, O_DQM, O_DQL, O_TSPR, O_TDMP, O_FFI, O_FFM, O_FFL, O_FFC, O_FFG, O_TTASK, O_TFF, O_TREF,
 O_FTASK, O_CONTACT, O_START, O_QUAT, O_GYRO, O_TMEAS) = range(33)
#: /outer field names in the order of the offsets above
OUTER_OFFSET_FIELDS = ("t_s", "x_des", "x", "xd_des", "xd", "r_des", "r", "e_r", "edot_r", "k_vs", "k_d",
                       "q_ref", "dq_ref", "alpha_ref", "q_motor", "dq_motor", "dq_load_est", "tau_spring",
                       "tau_damper", "tau_ff_inertia", "tau_ff_friction_motor", "tau_ff_friction_load",
                       "tau_ff_coriolis", "tau_ff_gravity", "tau_task", "tau_ff", "tau_ref", "f_task", "contact",
                       "stance_start", "imu_quat", "imu_gyro", "tau_measured")

# Work vector W of the outer tick (float64): what part A leaves for part B
W_J = 0                # (4, 3, 3) foot Jacobian, row-major per leg
W_TAU_LAW = 36         # (12,) compliance torque (spring + damper)
W_KDES = 48            # (4,) scheduled stiffness (read by the caller to raise eq. (10)'s error)
W_REF = 52             # (4, 9) joint references of each leg: q, dq, alpha
W_JR = 88              # (3, 3) the Jacobian of the joint references (scratch)
W_LU = 97              # (3, 4) elimination scratch of _solve3
W_ACC = 109            # (4, 3) mass-weighted link accelerations (Coriolis)
W_LJ = 121             # (4, 3, 3) link Jacobians (Coriolis)
W_SIZE = 157

#: return codes of the outer kernels
OK, ERR_WIRE = 0, 1


@_njit
def _schedule(kind, p0, p1, p2, p3, x):
    """One gain of :mod:`scitdog_cli.control.gains` (the ``evaluate`` of each class, same
    operations): constant ``p0``; sech, paper eq. (11) (``p0 + p1 / cosh(min(|p2 x|, 700))``);
    erf, paper eq. (12) (``p0 + (1 + erf(-p2 x)) (0.5 p1)``); exponential, Fig. 6
    (``p0 expm1(min(|x| p1, p2))`` with ``p1 = 1 / e_unit``, ``p2`` the argument cap)."""
    if kind == SCHED_CONSTANT:
        return p0
    if kind == SCHED_SECH:
        o = abs(x * p2)
        if not (o <= 700.0 or o != o):
            o = 700.0
        o = math.cosh(o)
        o = 1.0 / o
        o = o * p1
        return o + p0
    if kind == SCHED_ERF:
        o = x * (-p2)
        o = math.erf(o)
        o = o + 1.0
        o = o * (0.5 * p1)
        return o + p0
    o = abs(x)
    o = o * p1
    if not (o <= p2 or o != o):
        o = p2
    o = math.expm1(o)
    return o * p0


@_njit
def _mod2pi(x):
    """``np.mod(x, 2 pi)``: Python's float ``%`` (fmod, then the divisor's sign), as numpy's."""
    return x % (2.0 * math.pi)


@_njit
def _solve3(W, jo, b0, b1, b2):
    """``J^-1 b`` for the 3x3 row-major ``J = W[jo:jo + 9]``, by Gaussian elimination with
    partial pivoting (LAPACK ``dgesv``'s algorithm for n = 3: ``numpy.linalg.solve``), in the
    scratch ``W[W_LU:W_LU + 12]``. Returns (ok, x0, x1, x2); ok is False for an exactly
    singular matrix (numpy raises LinAlgError)."""
    for i in range(3):
        for j in range(3):
            W[W_LU + 4 * i + j] = W[jo + 3 * i + j]
    W[W_LU + 3] = b0
    W[W_LU + 7] = b1
    W[W_LU + 11] = b2
    for k in range(3):
        p = k
        m = abs(W[W_LU + 4 * k + k])
        for i in range(k + 1, 3):
            v = abs(W[W_LU + 4 * i + k])
            if v > m:
                m = v
                p = i
        if W[W_LU + 4 * p + k] == 0.0:
            return False, 0.0, 0.0, 0.0
        if p != k:
            for j in range(4):
                t = W[W_LU + 4 * k + j]
                W[W_LU + 4 * k + j] = W[W_LU + 4 * p + j]
                W[W_LU + 4 * p + j] = t
        inv = 1.0 / W[W_LU + 4 * k + k]
        for i in range(k + 1, 3):
            f = W[W_LU + 4 * i + k] * inv
            for j in range(k + 1, 4):
                W[W_LU + 4 * i + j] = W[W_LU + 4 * i + j] - f * W[W_LU + 4 * k + j]
    x2 = W[W_LU + 11] / W[W_LU + 10]
    x1 = (W[W_LU + 7] - W[W_LU + 6] * x2) / W[W_LU + 5]
    x0 = (W[W_LU + 3] - W[W_LU + 1] * x1 - W[W_LU + 2] * x2) / W[W_LU + 0]
    return True, x0, x1, x2


@_njit
def _point(s0, c0, s1, c1, s12, c12, a, b, sd):
    """:func:`scitdog_cli.model.kinematics.point_kernel` for one point: position and the
    Jacobian entries (the (0, 0) entry is 0): (px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22)."""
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


@_njit
def _joint_refs(P, sig, off, xdd, W, l):
    """Joint references of leg ``l`` from its foot target (:class:`scitdog_cli.model.kinematics.
    JointReferences`: :func:`~scitdog_cli.model.kinematics.inverse_kinematics`, ``dq = J^-1 pdot``,
    ``alpha = J^-1 (pddot - Jdot dq)``) into ``W[W_REF + 9 l:]`` (q, dq, alpha). Returns False
    where the numpy code raises (unreachable target, singular leg).
    ``W[W_JR:]``, ``W[W_LU:]``: scratch."""
    l1 = P[P_L1]
    l2 = P[P_L2]
    d = P[P_D]
    side = P[P_SIDE + l]
    p0 = sig[off[O_XDES] + 3 * l]
    p1 = sig[off[O_XDES] + 3 * l + 1]
    p2 = sig[off[O_XDES] + 3 * l + 2]
    bad = False
    if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
        return bad
    rho = math.hypot(p1, p2)
    if rho < d - 1e-12 or rho != rho:
        return bad
    rr = rho if rho >= 1e-300 else 1e-300
    cphi = side * d / rr
    if cphi > 1.0:
        cphi = 1.0
    if cphi < -1.0:
        cphi = -1.0
    q0 = math.atan2(p2, p1) + math.acos(cphi)
    q0 = _mod2pi(q0 + math.pi) - math.pi
    s0 = math.sin(q0)
    c0 = math.cos(q0)
    vx = p0
    vz = -s0 * p1 + c0 * p2
    r2 = vx * vx + vz * vz
    c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not (c2 >= -1.0 - 1e-9 and c2 <= 1.0 + 1e-9):
        return bad
    cc = c2
    if cc > 1.0:
        cc = 1.0
    if cc < -1.0:
        cc = -1.0
    q2 = -math.acos(cc)
    q1 = math.atan2(-vx, -vz) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    q1 = _mod2pi(q1 + math.pi) - math.pi
    # Jacobian at q (trig_full + point_kernel of the foot)
    s1 = math.sin(q1)
    c1 = math.cos(q1)
    q12 = q1 + q2
    s12 = math.sin(q12)
    c12 = math.cos(q12)
    sd = P[P_SD + l]
    px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = _point(s0, c0, s1, c1, s12, c12, l1, l2, sd)
    W[W_JR + 0] = 0.0
    W[W_JR + 1] = j01
    W[W_JR + 2] = j02
    W[W_JR + 3] = j10
    W[W_JR + 4] = j11
    W[W_JR + 5] = j12
    W[W_JR + 6] = j20
    W[W_JR + 7] = j21
    W[W_JR + 8] = j22
    ok, w0, w1, w2 = _solve3(W, W_JR, sig[off[O_XDDES] + 3 * l], sig[off[O_XDDES] + 3 * l + 1],
                             sig[off[O_XDDES] + 3 * l + 2])
    if not ok:
        return bad
    # Jdot dq of the foot (JointReferences._acceleration_bias, operation for operation)
    a = l1
    b = l2
    w12 = w1 + w2
    w1s = w1 * w1
    w12s = w12 * w12
    w0s = w0 * w0
    v2 = -a * c1
    v2 = v2 - b * c12
    vd2 = a * s1
    vd2 = vd2 * w1
    t = b * s12
    t = t * w12
    vd2 = vd2 + t
    u0 = a * s1
    u0 = u0 * w1s
    t = b * s12
    t = t * w12s
    u0 = u0 + t
    u1 = (-2.0 * w0) * vd2
    u1 = u1 - w0s * sd
    u2 = a * c1
    u2 = u2 * w1s
    t = b * c12
    t = t * w12s
    u2 = u2 + t
    u2 = u2 - w0s * v2
    bias0 = u0
    bias1 = c0 * u1 - s0 * u2
    bias2 = s0 * u1 + c0 * u2
    ok, a0, a1, a2 = _solve3(W, W_JR, xdd[l, 0] - bias0, xdd[l, 1] - bias1, xdd[l, 2] - bias2)
    if not ok:
        return bad
    o = W_REF + 9 * l
    W[o] = q0
    W[o + 1] = q1
    W[o + 2] = q2
    W[o + 3] = w0
    W[o + 4] = w1
    W[o + 5] = w2
    W[o + 6] = a0
    W[o + 7] = a1
    W[o + 8] = a2
    return True


@_njit
def outer_pre(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s):
    """Part A of one outer tick (everything before the task-force callback), into ``sig`` (the
    /outer row, already zeroed, with ``x_des``/``xd_des`` written by the trajectory), ``W``, the
    estimator ``state`` and ``R`` (the IMU attitude matrix the callback receives). Fuses:

    * joint references by inverse kinematics (:class:`scitdog_cli.model.kinematics.JointReferences`;
      the motor angles and zeros where the target is unreachable, as LegController.step);
    * stance starts and the load-velocity estimate, paper eq. (8)
      (:class:`scitdog_cli.control.estimator.LoadVelocityEstimator`, ``hold="zoh"``, reset of the
      knees of the legs that start a stance);
    * the kinematics of the cycle (:class:`scitdog_cli.model.leg_dynamics.LegModelKinematics`:
      foot, mass-weighted point, link masses; ``pdot``, ``r``, ``rdot``), gravity and Coriolis
      torques (:func:`~scitdog_cli.model.leg_dynamics.gravity_torque`,
      :func:`~scitdog_cli.model.leg_dynamics.coriolis_torque`);
    * the feed-forward, paper eq. (7) (:class:`scitdog_cli.control.feedforward.FeedForward`, with
      friction eqs. (3)-(4) of :mod:`scitdog_cli.model.motor_leg` and the knee drive's motor
      inertia and friction coupling of :class:`scitdog_cli.model.transmission.KneeDrive`: the knee
      motor's friction at its own velocity, on the knee and the swing);
    * the compliance law, paper eq. (9) with the schedules of eqs. (11)-(12) / Fig. 6 and the
      wire compensation eq. (10) (:class:`scitdog_cli.control.compliance.ComplianceLaw`,
      :mod:`scitdog_cli.control.gains`).

    Returns :data:`OK`, or :data:`ERR_WIRE` if a desired stiffness reached the wire's (the
    caller raises eq. (10)'s error through the owner, from ``W[W_KDES:]``).
    """
    sig[off[O_T]] = t_s
    for i in range(12):
        sig[off[O_TMEAS] + i] = tau_meas[i]
    # 1. joint references (all legs, or the numpy path's fallback for all legs)
    ok = True
    for l in range(4):
        if not _joint_refs(P, sig, off, xdd, W, l):
            ok = False
            break
    if ok:
        for l in range(4):
            for jj in range(3):
                j = 3 * l + jj
                sig[off[O_QREF] + j] = W[W_REF + 9 * l + jj]
                sig[off[O_DQREF] + j] = W[W_REF + 9 * l + 3 + jj]
                sig[off[O_AREF] + j] = W[W_REF + 9 * l + 6 + jj]
    else:                       # as the numpy path: hold the measured angles, no motion
        for i in range(12):
            sig[off[O_QREF] + i] = q_m[i]
    # 2. stance starts, estimator reset (knees of the starting legs) and step, paper eq. (8)
    x1 = state[0]
    x2 = state[1]
    for l in range(4):
        c = contact[l]
        st = c and not prev[l]
        start[l] = st
        prev[l] = c
        if st:
            j = 3 * l + 2
            w = dq_m[j]
            x1[j] = w
            x2[j] = -P[P_SHIFT + j] * w
            state[4, j] = w
            state[5, j] = w
    _kernels.estimator_zoh(dq_m, coef, state)
    dql = state[5]
    # 3. attitude, gravity in the body frame
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    gw = -P[P_G]
    gb0 = R[0, 0] * 0.0 + R[1, 0] * 0.0 + R[2, 0] * gw
    gb1 = R[0, 1] * 0.0 + R[1, 1] * 0.0 + R[2, 1] * gw
    gb2 = R[0, 2] * 0.0 + R[1, 2] * 0.0 + R[2, 2] * gw
    grav_ff = P[P_GRAV_FF] != 0.0
    eps = P[P_EPS]
    coupled = P[P_COUPLED] != 0.0
    k_span = P[P_KSPAN]
    use_wc = P[P_USE_WC] != 0.0
    use_cap = P[P_USE_CAP] != 0.0
    ok_wire = True
    l1 = P[P_L1]
    l2 = P[P_L2]
    for l in range(4):
        j0 = 3 * l
        q0 = q_m[j0]
        q1 = q_m[j0 + 1]
        q2 = q_m[j0 + 2]
        w0 = dq_m[j0]
        w1 = dq_m[j0 + 1]
        w2 = dq_m[j0 + 2]
        s0 = math.sin(q0)
        c0 = math.cos(q0)
        s1 = math.sin(q1)
        c1 = math.cos(q1)
        s2 = math.sin(q2)
        c2 = math.cos(q2)
        q12 = q1 + q2
        s12 = math.sin(q12)
        c12 = math.cos(q12)
        sd = P[P_SD + l]
        # the foot
        px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = _point(s0, c0, s1, c1, s12, c12, l1, l2, sd)
        jw = W_J + 9 * l
        W[jw + 0] = 0.0
        W[jw + 1] = j01
        W[jw + 2] = j02
        W[jw + 3] = j10
        W[jw + 4] = j11
        W[jw + 5] = j12
        W[jw + 6] = j20
        W[jw + 7] = j21
        W[jw + 8] = j22
        xd0 = 0.0 * w0 + j01 * w1 + j02 * w2
        xd1 = j10 * w0 + j11 * w1 + j12 * w2
        xd2 = j20 * w0 + j21 * w1 + j22 * w2
        sig[off[O_X] + j0] = px
        sig[off[O_X] + j0 + 1] = py
        sig[off[O_X] + j0 + 2] = pz
        sig[off[O_XD] + j0] = xd0
        sig[off[O_XD] + j0 + 1] = xd1
        sig[off[O_XD] + j0 + 2] = xd2
        # radial coordinate (kinematics.radial_kernel)
        rr = c2 * P[P_CR2]
        rr = rr + P[P_CR0]
        if rr < 0.0:
            rr = 0.0
        rr = math.sqrt(rr)
        rd = s2 * P[P_CRD]
        rd = rd * w2
        rd = rd / rr
        sig[off[O_R] + l] = rr
        # gravity: -(g_body . J of the mass-weighted point)
        if grav_ff:
            mx, my, mz, m10, m20, m01, m11, m21, m02, m12, m22 = _point(
                s0, c0, s1, c1, s12, c12, P[P_MA], P[P_MB], P[P_MSD + l])
            sig[off[O_FFG] + j0] = -(gb0 * 0.0 + gb1 * m10 + gb2 * m20)
            sig[off[O_FFG] + j0 + 1] = -(gb0 * m01 + gb1 * m11 + gb2 * m21)
            sig[off[O_FFG] + j0 + 2] = -(gb0 * m02 + gb1 * m12 + gb2 * m22)
        # Coriolis: sum_k m_k J_k^T (Jdot_k dq) of the link masses
        w12 = w1 + w2
        w1s = w1 * w1
        w12s = w12 * w12
        w0s = w0 * w0
        m2w0 = w0 * -2.0
        for k in range(4):
            a = P[P_AM + k]
            b = P[P_BM + k]
            kx, ky, kz, k10, k20, k01, k11, k21, k02, k12, k22 = _point(s0, c0, s1, c1, s12, c12, a, b, sd)
            as1 = s1 * a
            ac1 = c1 * a
            bs12 = s12 * b
            bc12 = c12 * b
            v2 = -(ac1 + bc12)
            vd2 = as1 * w1 + bs12 * w12
            R0 = as1 * w1s + bs12 * w12s
            R1 = ac1 * w1s + bc12 * w12s
            u1 = m2w0 * vd2 - w0s * sd
            u2 = R1 - w0s * v2
            mk = P[P_MASS + k]
            W[W_ACC + 3 * k] = R0 * mk
            W[W_ACC + 3 * k + 1] = (c0 * u1 - s0 * u2) * mk
            W[W_ACC + 3 * k + 2] = (s0 * u1 + c0 * u2) * mk
            o = W_LJ + 9 * k
            W[o + 0] = 0.0
            W[o + 1] = k01
            W[o + 2] = k02
            W[o + 3] = k10
            W[o + 4] = k11
            W[o + 5] = k12
            W[o + 6] = k20
            W[o + 7] = k21
            W[o + 8] = k22
        for jj in range(3):
            sc = 0.0
            for k in range(4):
                for i in range(3):
                    sc = sc + W[W_ACC + 3 * k + i] * W[W_LJ + 9 * k + 3 * i + jj]
            sig[off[O_FFC] + j0 + jj] = sc
        # feed-forward, paper eq. (7)
        for jj in range(3):
            j = j0 + jj
            al = sig[off[O_AREF] + j]
            wm = dq_m[j]
            if coupled and jj == 2:       # the knee rotor turns at knee + swing (T omega)
                wm = wm + dq_m[j0 + 1]
            wl = dql[j]
            a_ = P[P_JFF + j] * al
            th_m = math.tanh(wm / eps)
            th_l = math.tanh(wl / eps)
            m_ = th_m * P[P_CFM + j]
            m_ = m_ + P[P_BMV + j] * wm
            f_ = th_l * P[P_CFL + j]
            f_ = f_ + P[P_BLV + j] * wl
            tot = a_ + m_
            tot = tot + f_
            tot = tot + sig[off[O_FFC] + j]
            tot = tot + sig[off[O_FFG] + j]
            sig[off[O_FFI] + j] = a_
            sig[off[O_FFM] + j] = m_
            sig[off[O_FFL] + j] = f_
            sig[off[O_TFF] + j] = tot
        if coupled:         # T^T f_m: the knee motor's friction also acts on the swing carrying it
            mk = sig[off[O_FFM] + j0 + 2]
            sig[off[O_FFM] + j0 + 1] = sig[off[O_FFM] + j0 + 1] + mk
            sig[off[O_TFF] + j0 + 1] = sig[off[O_TFF] + j0 + 1] + mk
        if coupled:         # T^T diag(J_m) T - diag(J_m): the knee motor turns with the swing
            jk = P[P_JK + l]
            a1 = sig[off[O_AREF] + j0 + 1]
            a2 = sig[off[O_AREF] + j0 + 2]
            e1 = a1 + a2
            e1 = e1 * jk
            e2 = a1 * jk
            sig[off[O_FFI] + j0] = sig[off[O_FFI] + j0] + 0.0
            sig[off[O_FFI] + j0 + 1] = sig[off[O_FFI] + j0 + 1] + e1
            sig[off[O_FFI] + j0 + 2] = sig[off[O_FFI] + j0 + 2] + e2
            sig[off[O_TFF] + j0] = sig[off[O_TFF] + j0] + 0.0
            sig[off[O_TFF] + j0 + 1] = sig[off[O_TFF] + j0 + 1] + e1
            sig[off[O_TFF] + j0 + 2] = sig[off[O_TFF] + j0 + 2] + e2
        # compliance law, paper eq. (9)
        xdes0 = sig[off[O_XDES] + j0]
        xdes1 = sig[off[O_XDES] + j0 + 1]
        xdes2 = sig[off[O_XDES] + j0 + 2]
        vdes0 = sig[off[O_XDDES] + j0]
        vdes1 = sig[off[O_XDDES] + j0 + 1]
        vdes2 = sig[off[O_XDDES] + j0 + 2]
        e0 = xdes0 - px
        e1_ = xdes1 - py
        e2_ = xdes2 - pz
        ed0 = vdes0 - xd0
        ed1 = vdes1 - xd1
        ed2 = vdes2 - xd2
        sd0 = s0 * sd
        sd1 = c0 * sd
        d0 = xdes0
        d1 = xdes1 - sd1
        d2 = xdes2 - sd0
        X0 = sd0 * w0
        X1 = sd1 * w0
        dd0 = vdes0
        dd1 = vdes1 + X0
        dd2 = vdes2 - X1
        rdot_des = d0 * dd0 + d1 * dd1 + d2 * dd2
        r_des = d0 * d0 + d1 * d1 + d2 * d2
        r_des = math.sqrt(r_des)
        rdot_des = rdot_des / r_des
        e_r = r_des - rr
        edot_r = rdot_des - rd
        sig[off[O_RDES] + l] = r_des
        sig[off[O_ER] + l] = e_r
        sig[off[O_EDR] + l] = edot_r
        k_des = _schedule(P[P_ST_KIND], P[P_ST_0], P[P_ST_1], P[P_ST_2], P[P_ST_3], e_r)
        if use_wc:
            if use_cap:
                cap = P[P_CAP + l]
                if not (k_des <= cap or k_des != k_des):
                    k_des = cap
            K_w = P[P_KW + l]
            if k_des >= K_w:
                ok_wire = False
            kv = k_des / K_w
            kv = 1.0 - kv
            kv = 1.0 / kv
            kv = kv - 1.0
            kv = kv * K_w
        else:
            kv = k_des
        W[W_KDES + l] = k_des
        k_d = _schedule(P[P_DA_KIND], P[P_DA_0], P[P_DA_1], P[P_DA_2], P[P_DA_3], edot_r)
        sig[off[O_KVS] + l] = kv
        sig[off[O_KD] + l] = k_d
        ke0 = e0 * kv
        ke1 = e1_ * kv
        ke2 = e2_ * kv
        for jj in range(3):
            ja = W[jw + jj]
            jb = W[jw + 3 + jj]
            jc = W[jw + 6 + jj]
            ts = ke0 * ja + ke1 * jb + ke2 * jc
            td = ed0 * ja + ed1 * jb + ed2 * jc
            td = td * (k_span if jj == 0 else k_d)
            sig[off[O_TSPR] + j0 + jj] = ts
            sig[off[O_TDMP] + j0 + jj] = td
            W[W_TAU_LAW + j0 + jj] = ts + td
    for i in range(12):
        sig[off[O_DQL] + i] = dql[i]
    return OK if ok_wire else ERR_WIRE


@_njit
def _clamp(v, hi):
    """``np.maximum(np.minimum(v, hi), -hi)`` (NaN propagating)."""
    if not (v <= hi or v != v):
        v = hi
    if not (v >= -hi or v != v):
        v = -hi
    return v


@_njit
def outer_post(sig, off, P, W, f, has_f, q_m, dq_m, contact, start, quat, gyro, tau_out):
    """Part B of one outer tick, after the task-force callback: ``tau_task = J^T f``
    (LegController.step's ``einsum``), ``tau_ref = tau_law + tau_alpha + tau_task`` clamped per
    joint (decoupled drive) or per motor through the knee drive (``T^-T``, clamp, ``T^T``:
    :class:`scitdog_cli.model.transmission.KneeDrive`) into ``tau_out``, and the remaining
    /outer signals."""
    if has_f:
        for l in range(4):
            jw = W_J + 9 * l
            f0 = f[l, 0]
            f1 = f[l, 1]
            f2 = f[l, 2]
            for jj in range(3):
                sig[off[O_FTASK] + 3 * l + jj] = f[l, jj]
                sig[off[O_TTASK] + 3 * l + jj] = W[jw + jj] * f0 + W[jw + 3 + jj] * f1 + W[jw + 6 + jj] * f2
    hi = P[P_CLAMP_JOINT]
    lo = -hi
    for i in range(12):
        t = W[W_TAU_LAW + i] + sig[off[O_TFF] + i]
        t = t + sig[off[O_TTASK] + i]
        sig[off[O_TREF] + i] = t
        v = t
        if not (v <= hi or v != v):
            v = hi
        if not (v >= lo or v != v):
            v = lo
        tau_out[i] = v
    if P[P_COUPLED] != 0.0:
        tm_max = P[P_TAU_MAX]
        for l in range(4):
            j = 3 * l
            m0 = _clamp(tau_out[j], tm_max)
            m1 = _clamp(tau_out[j + 1] - tau_out[j + 2], tm_max)
            m2 = _clamp(tau_out[j + 2], tm_max)
            tau_out[j] = m0
            tau_out[j + 1] = m1 + m2
            tau_out[j + 2] = m2
    for i in range(12):
        sig[off[O_QM] + i] = q_m[i]
        sig[off[O_DQM] + i] = dq_m[i]
    for l in range(4):
        sig[off[O_CONTACT] + l] = 1.0 if contact[l] else 0.0
        sig[off[O_START] + l] = 1.0 if start[l] else 0.0
    for i in range(quat.shape[0]):
        sig[off[O_QUAT] + i] = quat[i]
    for i in range(gyro.shape[0]):
        sig[off[O_GYRO] + i] = gyro[i]


@_njit
def outer_tick(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s,
               tau_out):
    """:func:`outer_pre` then :func:`outer_post` without a task force: the whole outer tick in
    one call. Returns the code of :func:`outer_pre` (``tau_out`` is written only if OK)."""
    rc = outer_pre(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s)
    if rc != OK:
        return rc
    outer_post(sig, off, P, W, xdd, False, q_m, dq_m, contact, start, quat, gyro, tau_out)
    return OK


# =============================================================================================
# The simulated robot (backends/sim/backend.py: SimBackend.apply_action)
# =============================================================================================
# Parameter vector B of the backend (float64)
(B_INV_KI, B_IMAX, B_DT, B_KP, B_KI, B_A, B_KI_NM, B_YMAX, B_R, B_SIGMA_I, B_SD_Q, B_ENC_RES, B_ENC_INV,
 B_INV_DT, B_VEL_A, B_E, B_F, B_INV_R, B_KE, B_RL, B_ROBOT_SENSORS, B_COUPLED, B_SD_DQ, B_SD_TILT, B_SD_GYRO,
 B_SD_ACC, B_DIV_LIMIT, B_CONTACT_N, B_G, B_IDEAL_CONTACT, B_ON_N, B_OFF_N, B_L1, B_L2, B_MA, B_MB,
 B_PRESS, B_TAU_MAX, B_GRF) = range(39)
B_SD = 48              # (4,) side d of the foot
B_MSD = 52             # (4,) of the mass-weighted point
B_WIRE = 56            # (4, 3) coefficients of tau_wire over the qpos entries IX[X_DIX + D_WIRE:]
B_T0 = 68              # start of the time column's time rows (the backend's (n_sub,) tick ends)
B_T_BASE = 39          # the period's start time (s), written per period by the caller
B_TILT = 40            # (4,) the IMU's tilt-bias quaternion (drawn per seed)
B_GYRO_BIAS = 44       # (3,) the gyro bias (SimBackend._gyro_bias is a view)
B_SIZE = 68            # + n_sub

# The derived-column block of IX (from X_DIX): the /inner columns the numpy path computes as raw @ S
D_LOAD_Q, D_LOAD_V, D_WIRE = 0, 12, 24     # load qpos / dof addresses (12 each), wire terms (4 x 3)
D_COL_QM = 36          # first derived column (q_motor); then dq_motor, q_load, dq_load, tau_wire
D_SIZE = 37

# Rows of the firmware state array FW (InnerLoop.state_rows, (FW_ROWS, n)): its public arrays
(FW_IDES, FW_IMEAS, FW_IOUT, FW_TAUF, FW_TAUO, FW_VOLT, FW_INTEG, FW_Y, FW_NOISE) = range(9)
FW_ROWS = 9
# Rows of the backend's encoder / drive / winding array EN (EN_ROWS, 12)
EN_THETA, EN_PREV, EN_VELF, EN_OMEGA, EN_TAUM, EN_ELI, EN_ELIM = range(7)
EN_ROWS = 7
# The backend's int array IX: motor qpos / dof addresses, firmware columns of inner_buf, the
# derived-column indices DIX, the measurement offsets, sensor addresses, contact-force indices
X_QADR, X_DADR, X_COL, X_DIX = 0, 12, 24, 29
X_MS = X_DIX + D_SIZE               # (8,) offsets of the measurement vector's fields
X_S_QUAT, X_S_GYRO, X_S_ACC, X_S_PRESS = X_MS + 8, X_MS + 9, X_MS + 10, X_MS + 11
X_GRF = X_MS + 12                   # (12,) sensordata index of each leg's contact force
X_WARN = X_GRF + 12                 # (4,) MuJoCo warning ids of the divergence test
X_SIZE = X_WARN + 4


@_njit
def _rows(k, B, FW, qpos, qvel, ibuf, IX):
    """The end-of-tick row ``k`` of SimBackend.inner_buf: its time, the firmware arrays, and the
    motor / load columns the numpy path derives as ``raw @ S`` (motor and load angles and speeds
    by address; ``tau_wire = K_w (rotor - c swing - knee)`` summed in qpos order)."""
    ibuf[k, 0] = B[B_T0 + k] + B[B_T_BASE]
    for r in range(5):                              # i_des, i_meas, i_out, tau_filtered, tau_out
        o = IX[X_COL + r]
        for j in range(12):
            ibuf[k, o + j] = FW[r, j]
    d = X_DIX
    o = IX[d + D_COL_QM]
    for j in range(12):
        ibuf[k, o + j] = qpos[IX[X_QADR + j]]
        ibuf[k, o + 12 + j] = qvel[IX[X_DADR + j]]
        ibuf[k, o + 24 + j] = qpos[IX[d + D_LOAD_Q + j]]
        ibuf[k, o + 36 + j] = qvel[IX[d + D_LOAD_V + j]]
    for l in range(4):
        w = 0.0
        for i in range(3):
            w = w + B[B_WIRE + 3 * l + i] * qpos[IX[d + D_WIRE + 3 * l + i]]
        ibuf[k, o + 48 + l] = w


@_njit
def fw_tick(k, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, tau_ref, applied):
    """Firmware tick ``k`` of an outer period (SimBackend.apply_action's loop body up to the
    first physics step): the rows of tick ``k - 1``; the encoder sample and velocity estimate
    (SimBackend._encoder_tick); the firmware current loop (:meth:`scitdog_cli.control.inner_loop.
    InnerLoop.tick`, through :func:`scitdog_cli._kernels.firmware_tick`); the first physics
    step's winding current (:meth:`~scitdog_cli.control.inner_loop.InnerLoop.advance`,
    :class:`scitdog_cli.model.motor_electrics.MotorElectrics`) at the motor speeds in ``qvel``,
    into ``ctrl``. ``NZ``: the period's standard normal draws (current noise (n_sub, 12), then
    encoder noise (n_sub, 12), then :func:`period_end`'s), scaled here.
    At ``k = 0`` first the period's motor torques: ``T^-T tau_ref`` clamped to the motor limit
    into ``EN[EN_TAUM]`` and ``T^T`` of them into ``applied`` (the knee drive,
    :class:`scitdog_cli.model.transmission.KneeDrive`)."""
    if k == 0:
        hi = B[B_TAU_MAX]
        coupled = B[B_COUPLED] != 0.0
        for l in range(4):
            j = 3 * l
            m1 = tau_ref[j + 1] - tau_ref[j + 2] if coupled else tau_ref[j + 1]
            m0 = _clamp(tau_ref[j], hi)
            m1 = _clamp(m1, hi)
            m2 = _clamp(tau_ref[j + 2], hi)
            EN[EN_TAUM, j] = m0
            EN[EN_TAUM, j + 1] = m1
            EN[EN_TAUM, j + 2] = m2
            applied[j] = m0
            applied[j + 1] = m1 + m2 if coupled else m1
            applied[j + 2] = m2
    else:
        _rows(k - 1, B, FW, qpos, qvel, ibuf, IX)
    rl = B[B_RL] != 0.0
    ne = ibuf.shape[0] * 12 + 12 * k          # this tick's encoder draws
    nc = 12 * k                               # and current draws
    if B[B_ROBOT_SENSORS] != 0.0:
        sd_q = B[B_SD_Q]
        res = B[B_ENC_RES]
        inv = B[B_ENC_INV]
        inv_dt = B[B_INV_DT]
        a = B[B_VEL_A]
        for j in range(12):
            x = qpos[IX[X_QADR + j]]
            if sd_q > 0.0:
                x = x + NZ[ne + j] * sd_q
            if res > 0.0:
                x = x * inv
                x = np.rint(x)
                x = x * res
            EN[EN_THETA, j] = x
            d = x - EN[EN_PREV, j]
            d = d * inv_dt
            d = d - EN[EN_VELF, j]
            d = d * a
            EN[EN_VELF, j] = EN[EN_VELF, j] + d
            EN[EN_PREV, j] = x
    sig_i = B[B_SIGMA_I]
    use_noise = sig_i > 0.0
    if use_noise:
        for j in range(12):
            FW[FW_NOISE, j] = NZ[nc + j] * sig_i
    _kernels.firmware_tick(EN[EN_TAUM], FW[FW_NOISE], use_noise, rl, B[B_INV_KI], B[B_IMAX], B[B_DT], B[B_KP],
                           B[B_KI], B[B_A], B[B_KI_NM], B[B_YMAX], B[B_R], EN[EN_ELI] if rl else FW[FW_IOUT],
                           FW[FW_IDES], FW[FW_IMEAS], FW[FW_INTEG], FW[FW_Y], sat, FW[FW_TAUF], FW[FW_VOLT],
                           FW[FW_IOUT], FW[FW_TAUO])
    substep(B, FW, EN, qvel, ctrl, IX)


@_njit
def substep(B, FW, EN, qvel, ctrl, IX):
    """One physics step's firmware side: the motor speeds ``qvel[dadr]``, the winding current
    over the step (``rl``; :meth:`scitdog_cli.control.inner_loop.InnerLoop.advance`) and its
    torque into ``ctrl``."""
    if B[B_RL] != 0.0:
        for j in range(12):
            EN[EN_OMEGA, j] = qvel[IX[X_DADR + j]]
        _kernels.winding_advance(FW[FW_VOLT], EN[EN_OMEGA], B[B_KE], B[B_INV_R], B[B_E], B[B_F], B[B_KI_NM],
                                 EN[EN_ELI], EN[EN_ELIM], FW[FW_TAUO], FW[FW_IOUT])
    for j in range(12):
        ctrl[j] = FW[FW_TAUO, j]


@_njit
def _qmul(aw, ax, ay, az, bw, bx, by, bz):
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@_njit
def period_end(B, FW, EN, qpos, qvel, ibuf, IX, sdata, imu, NZ, imu_sample, meas, grf, ring, w, r, obs, foot,
               est_contact, est_fn, cw, warn):
    """The end of an outer period (SimBackend.apply_action after the physics loop): the last
    tick's rows; the cheap divergence test (``|qvel|`` limit, finite torques and positions;
    returns -1, having measured nothing, if it fails: the caller diagnoses and raises; else the
    sum of MuJoCo's warning counters ``warn[IX[X_WARN:]]``, which the caller compares); then
    SimBackend._measure (encoders through the knee drive's ``T^-1``, measured current and
    ``T^T K_I i``, the IMU at its rate with tilt bias, gyro bias and noise, the contact forces)
    and SimBackend._publish (latency ring: write row ``w``, read row ``r``; the contact from the
    torque estimator, :class:`scitdog_cli.control.contact.TorqueContactEstimator`, whose
    ``contact``/``normal_force_N`` arrays are updated, or the delayed true switch).
    ``NZ[2 n_sub 12:]``: the period's standard normal draws for velocity (12) and IMU (3 per
    noisy channel), in the numpy path's order. ``cw`` (51,): scratch."""
    n_sub = ibuf.shape[0]
    _rows(n_sub - 1, B, FW, qpos, qvel, ibuf, IX)
    ms = IX[X_MS:X_MS + 8]
    s_quat, s_gyro, s_acc, s_press = IX[X_S_QUAT], IX[X_S_GYRO], IX[X_S_ACC], IX[X_S_PRESS]
    nk = 2 * n_sub * 12                        # NZ: current and encoder draws, then these
    vmax = 0.0
    for i in range(qvel.shape[0]):
        v = abs(qvel[i])
        if v > vmax or v != v:          # np.maximum.reduce: NaN propagates
            vmax = v
    s = 0.0
    o = IX[X_COL + 4]
    for k in range(n_sub):
        for j in range(12):
            s = s + ibuf[k, o + j]
    sq = 0.0
    for i in range(qpos.shape[0]):
        sq = sq + qpos[i]
    if not (vmax <= B[B_DIV_LIMIT] and math.isfinite(s) and math.isfinite(sq)):
        return -1
    nwarn = 0
    for i in range(4):
        nwarn += warn[IX[X_WARN + i]]
    coupled = B[B_COUPLED] != 0.0
    # encoders (motor space -> joint space) and velocities
    for j in range(12):
        if B[B_ROBOT_SENSORS] != 0.0:
            meas[ms[0] + j] = EN[EN_PREV, j]
            meas[ms[1] + j] = EN[EN_VELF, j]
        else:
            meas[ms[0] + j] = qpos[IX[X_QADR + j]]
            meas[ms[1] + j] = qvel[IX[X_DADR + j]]
    if coupled:
        for l in range(4):
            meas[ms[0] + 3 * l + 2] = meas[ms[0] + 3 * l + 2] - meas[ms[0] + 3 * l + 1]
            meas[ms[1] + 3 * l + 2] = meas[ms[1] + 3 * l + 2] - meas[ms[1] + 3 * l + 1]
    if B[B_ROBOT_SENSORS] != 0.0 and B[B_SD_DQ] > 0.0:
        for j in range(12):
            meas[ms[1] + j] = meas[ms[1] + j] + NZ[nk + j] * B[B_SD_DQ]
        nk += 12
    KI = B[B_KI_NM]
    for j in range(12):
        meas[ms[2] + j] = FW[FW_IMEAS, j]
        meas[ms[3] + j] = FW[FW_IMEAS, j] * KI
    if coupled:
        for l in range(4):
            meas[ms[3] + 3 * l + 1] = meas[ms[3] + 3 * l + 1] + meas[ms[3] + 3 * l + 2]
    # IMU
    if imu_sample:
        qw, qx, qy, qz = sdata[s_quat], sdata[s_quat + 1], sdata[s_quat + 2], sdata[s_quat + 3]
        sd_tilt = B[B_SD_TILT]
        t = B_TILT
        if sd_tilt > 0.0 or B[t] != 1.0:
            qw, qx, qy, qz = _qmul(qw, qx, qy, qz, B[t], B[t + 1], B[t + 2], B[t + 3])
            if sd_tilt > 0.0:
                rx = NZ[nk] * sd_tilt
                ry = NZ[nk + 1] * sd_tilt
                nk += 3
                th = math.sqrt(rx * rx + ry * ry)
                if th == 0.0:
                    bw, bx, by = 1.0, 0.0, 0.0
                else:
                    sn = math.sin(0.5 * th) / th
                    bw, bx, by = math.cos(0.5 * th), rx * sn, ry * sn
                qw, qx, qy, qz = _qmul(qw, qx, qy, qz, bw, bx, by, 0.0)
        imu[0] = qw
        imu[1] = qx
        imu[2] = qy
        imu[3] = qz
        for i in range(3):
            imu[4 + i] = sdata[s_gyro + i] + B[B_GYRO_BIAS + i]
        if B[B_SD_GYRO] > 0.0:
            for i in range(3):
                imu[4 + i] = imu[4 + i] + NZ[nk + i] * B[B_SD_GYRO]
            nk += 3
        for i in range(3):
            imu[7 + i] = sdata[s_acc + i]
        if B[B_SD_ACC] > 0.0:
            for i in range(3):
                imu[7 + i] = imu[7 + i] + NZ[nk + i] * B[B_SD_ACC]
            nk += 3
    for i in range(4):
        meas[ms[4] + i] = imu[i]
    for i in range(3):
        meas[ms[5] + i] = imu[4 + i]
        meas[ms[6] + i] = imu[7 + i]
    # contact forces (truth) and the true switch
    for l in range(4):
        for i in range(3):
            grf[l, i] = sdata[IX[X_GRF + 3 * l + i]] if B[B_GRF] != 0.0 else 0.0
    if s_press >= 0:
        pl = int(B[B_PRESS])
        for i in range(3):
            grf[pl, i] = grf[pl, i] + sdata[s_press + i]
    for l in range(4):
        meas[ms[7] + l] = 1.0 if grf[l, 2] > B[B_CONTACT_N] else 0.0
    # publish: latency ring
    nm = meas.shape[0]
    for i in range(nm):
        ring[w, i] = meas[i]
    for i in range(nm):
        obs[i] = ring[r, i]
    if B[B_IDEAL_CONTACT] != 0.0:
        for l in range(4):
            foot[l] = obs[ms[7] + l] > 0.5
        return nwarn
    # the torque contact estimator on the delayed measurement
    qw, qx, qy, qz = obs[ms[4]], obs[ms[4] + 1], obs[ms[4] + 2], obs[ms[4] + 3]
    g = B[B_G]
    gb0 = -g * 2.0 * (qx * qz - qw * qy)
    gb1 = -g * 2.0 * (qy * qz + qw * qx)
    gb2 = -g * (1.0 - 2.0 * (qx * qx + qy * qy))
    inv = 1.0 / math.sqrt(gb0 * gb0 + gb1 * gb1 + gb2 * gb2)
    Jc = cw[0:36].reshape((4, 3, 3))
    rhs = cw[36:48].reshape((4, 3))
    gh = cw[48:51]
    gh[0] = gb0 * inv
    gh[1] = gb1 * inv
    gh[2] = gb2 * inv
    for l in range(4):
        j0 = ms[0] + 3 * l
        q0 = obs[j0]
        q1 = obs[j0 + 1]
        q2 = obs[j0 + 2]
        s0 = math.sin(q0)
        c0 = math.cos(q0)
        s1 = math.sin(q1)
        c1 = math.cos(q1)
        q12 = q1 + q2
        s12 = math.sin(q12)
        c12 = math.cos(q12)
        px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = _point(s0, c0, s1, c1, s12, c12, B[B_L1], B[B_L2],
                                                                    B[B_SD + l])
        Jc[l, 0, 0] = 0.0
        Jc[l, 0, 1] = j01
        Jc[l, 0, 2] = j02
        Jc[l, 1, 0] = j10
        Jc[l, 1, 1] = j11
        Jc[l, 1, 2] = j12
        Jc[l, 2, 0] = j20
        Jc[l, 2, 1] = j21
        Jc[l, 2, 2] = j22
        mx, my, mz, m10, m20, m01, m11, m21, m02, m12, m22 = _point(s0, c0, s1, c1, s12, c12, B[B_MA], B[B_MB],
                                                                    B[B_MSD + l])
        t3 = ms[3] + 3 * l
        rhs[l, 0] = obs[t3] - (-(gb0 * 0.0 + gb1 * m10 + gb2 * m20))
        rhs[l, 1] = obs[t3 + 1] - (-(gb0 * m01 + gb1 * m11 + gb2 * m21))
        rhs[l, 2] = obs[t3 + 2] - (-(gb0 * m02 + gb1 * m12 + gb2 * m22))
    _kernels.contact_normal(Jc, rhs, gh, est_fn)
    for l in range(4):
        fn = est_fn[l]
        if math.isfinite(fn):
            est_contact[l] = (fn > B[B_OFF_N]) if est_contact[l] else (fn > B[B_ON_N])
        foot[l] = est_contact[l]
    return nwarn


@_njit
def truth(tv, toff, last_load, sdata, s_com, xpos, xquat, body, site_xpos, foot_site, grf, contact_N, contact):
    """SimBackend.truth's copies into the truth vector ``tv`` (``toff``: starts of q_load (then
    dq_load and tau_wire, 28 values), com, trunk position, trunk quaternion, foot positions,
    contact) and the true contact flags (``grf_z > contact_N``) into ``contact`` and ``tv``."""
    for i in range(last_load.shape[0]):
        tv[toff[0] + i] = last_load[i]
    for i in range(3):
        tv[toff[1] + i] = sdata[s_com + i]
        tv[toff[2] + i] = xpos[body, i]
    for i in range(4):
        tv[toff[3] + i] = xquat[body, i]
    for l in range(4):
        for i in range(3):
            tv[toff[4] + 3 * l + i] = site_xpos[foot_site[l], i]
    for l in range(4):
        c = grf[l, 2] > contact_N
        contact[l] = c
        tv[toff[5] + l] = 1.0 if c else 0.0


@_njit
def radial_of_knee(q_knee, c_r2, c_r0, out):
    """:func:`scitdog_cli.model.kinematics.radial_of_knee` (``sqrt(max(cos(q2) 2 l1 l2 +
    l1^2 + l2^2, 0))``; ``c_r2 = 2 l1 l2``, ``c_r0 = l1^2 + l2^2``) into ``out``."""
    for l in range(out.shape[0]):
        r = math.cos(q_knee[l]) * c_r2
        r = r + c_r0
        if r < 0.0:
            r = 0.0
        out[l] = math.sqrt(r)
