"""The leg controller's outer tick as one compiled call: a composition of the owners' kernels.

:func:`outer_pre` (everything before the task-force callback) and :func:`outer_post` (after
it) run :meth:`scitdog_cli.control.leg_controller.LegController.step` in two numba calls
(:func:`outer_tick`: one, without a task force). No equation is written here: each block calls
the kernel of the module that owns it,

* joint references: :func:`scitdog_cli.model.kinematics.joint_references_leg` (IK, ``J^-1``);
* stance starts and the load-velocity estimate, paper eq. (8):
  :func:`scitdog_cli.control.estimator.estimator_reset`, :func:`~scitdog_cli.control.estimator.estimator_zoh`;
* the kinematics of the cycle: :func:`scitdog_cli.model.kinematics.point_jac`,
  :func:`~scitdog_cli.model.kinematics.radial_leg`; gravity and Coriolis torques:
  :func:`scitdog_cli.model.leg_dynamics.gravity_point_torque`,
  :func:`~scitdog_cli.model.leg_dynamics.coriolis_leg`;
* the feed-forward, paper eq. (7): :func:`scitdog_cli.control.feedforward.feedforward_joint`, with
  the knee drive's couplings (:func:`scitdog_cli.model.transmission.knee_inertia_coupling`);
* the compliance law, paper eq. (9) with eqs. (10)-(12):
  :func:`scitdog_cli.control.compliance.compliance_leg` (:func:`scitdog_cli.control.gains.gain`,
  :func:`~scitdog_cli.control.gains.wire_compensated`);
* the torque reference and its clamp: :func:`scitdog_cli.model.transmission.clamp_motor_torques`.

What stays here is the data flow: the layouts of the parameter vector ``P`` (filled once by
the controller from the owners' public parameters), the work vector ``W`` and the offsets
into the /outer row. The operations and their order are the owners' (``fastmath=False``), so
the tick equals the block-by-block composition of the controller's objects to rounding (the
small matrix products that the objects hand to BLAS are summed here in index order).

Thread safety: every kernel is ``nogil=True`` and works only on the arrays it is given; each
controller owns its buffers, so controllers can step in parallel threads.
"""
from __future__ import annotations

import math

from ..model.kernel_cache import AVAILABLE, njit
from ..model.kinematics import joint_references_leg, point_jac, radial_leg
from ..model.leg_dynamics import coriolis_leg, gravity_point_torque
from ..model.transmission import clamp_motor_torques, knee_inertia_coupling
from .compliance import compliance_leg
from .estimator import estimator_reset, estimator_zoh
from .feedforward import feedforward_joint

__all__ = ["AVAILABLE", "outer_pre", "outer_post", "outer_tick"]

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
W_LU = 97              # (3, 4) elimination scratch of kinematics.solve3
W_ACC = 109            # (4, 3) mass-weighted link accelerations (Coriolis)
W_LJ = 121             # (4, 3, 3) link Jacobians (Coriolis)
W_SIZE = 157

#: return codes of the outer kernels
OK, ERR_WIRE = 0, 1


@njit
def outer_pre(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s):
    """Part A of one outer tick (everything before the task-force callback), into ``sig`` (the
    /outer row, already zeroed, with ``x_des``/``xd_des`` written by the trajectory), ``W``, the
    estimator ``state`` and ``R`` (the IMU attitude matrix the callback receives): the joint
    references (the motor angles and zeros where the target is unreachable, as the block path),
    the stance starts and paper eq. (8), the kinematics, gravity and Coriolis torques, paper
    eq. (7) and paper eq. (9) (module docstring).

    Returns :data:`OK`, or :data:`ERR_WIRE` if a desired stiffness reached the wire's (the
    caller raises eq. (10)'s error through the owner, from ``W[W_KDES:]``).
    """
    sig[off[O_T]] = t_s
    for i in range(12):
        sig[off[O_TMEAS] + i] = tau_meas[i]
    # 1. joint references (all legs, or the block path's fallback for all legs)
    ok = True
    l1 = P[P_L1]
    l2 = P[P_L2]
    for l in range(4):
        o = off[O_XDES] + 3 * l
        v = off[O_XDDES] + 3 * l
        rok, q0, q1, q2, w0, w1, w2, a0, a1, a2 = joint_references_leg(
            l1, l2, P[P_D], P[P_SIDE + l], P[P_SD + l], sig[o], sig[o + 1], sig[o + 2], sig[v], sig[v + 1],
            sig[v + 2], xdd[l, 0], xdd[l, 1], xdd[l, 2], W, W_JR, W_LU)
        if not rok:
            ok = False
            break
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
    if ok:
        for l in range(4):
            for jj in range(3):
                j = 3 * l + jj
                sig[off[O_QREF] + j] = W[W_REF + 9 * l + jj]
                sig[off[O_DQREF] + j] = W[W_REF + 9 * l + 3 + jj]
                sig[off[O_AREF] + j] = W[W_REF + 9 * l + 6 + jj]
    else:                       # as the block path: hold the measured angles, no motion
        for i in range(12):
            sig[off[O_QREF] + i] = q_m[i]
    # 2. stance starts, estimator reset (knees of the starting legs) and step, paper eq. (8)
    shift = P[P_SHIFT:P_SHIFT + 12]
    for l in range(4):
        c = contact[l]
        st = c and not prev[l]
        start[l] = st
        prev[l] = c
        if st:
            j = 3 * l + 2
            estimator_reset(state, shift, j, dq_m[j])
    estimator_zoh(dq_m, coef, state)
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
        px, py, pz, j10, j20, j01, j11, j21, j02, j12, j22 = point_jac(s0, c0, s1, c1, s12, c12, l1, l2, sd)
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
        rr, rd = radial_leg(c2, s2, w2, P[P_CR2], P[P_CR0], P[P_CRD])
        sig[off[O_R] + l] = rr
        # gravity: -(g_body . J of the mass-weighted point)
        if grav_ff:
            mx, my, mz, m10, m20, m01, m11, m21, m02, m12, m22 = point_jac(
                s0, c0, s1, c1, s12, c12, P[P_MA], P[P_MB], P[P_MSD + l])
            g0, g1, g2 = gravity_point_torque(gb0, gb1, gb2, m10, m20, m01, m11, m21, m02, m12, m22)
            sig[off[O_FFG] + j0] = g0
            sig[off[O_FFG] + j0 + 1] = g1
            sig[off[O_FFG] + j0 + 2] = g2
        # Coriolis: sum_k m_k J_k^T (Jdot_k dq) of the link masses
        t0, t1, t2 = coriolis_leg(s0, c0, s1, c1, s12, c12, w0, w1, w2, sd, P, P_AM, P_BM, P_MASS, 4, W, W_ACC, W_LJ)
        sig[off[O_FFC] + j0] = t0
        sig[off[O_FFC] + j0 + 1] = t1
        sig[off[O_FFC] + j0 + 2] = t2
        # feed-forward, paper eq. (7)
        for jj in range(3):
            j = j0 + jj
            wm = dq_m[j]
            if coupled and jj == 2:       # the knee rotor turns at knee + swing (T omega)
                wm = wm + dq_m[j0 + 1]
            a_, m_, f_, tot = feedforward_joint(P[P_JFF + j], sig[off[O_AREF] + j], wm, dql[j], eps, P[P_CFM + j],
                                                P[P_CFL + j], P[P_BMV + j], P[P_BLV + j], sig[off[O_FFC] + j],
                                                sig[off[O_FFG] + j])
            sig[off[O_FFI] + j] = a_
            sig[off[O_FFM] + j] = m_
            sig[off[O_FFL] + j] = f_
            sig[off[O_TFF] + j] = tot
        if coupled:         # T^T f_m: the knee motor's friction also acts on the swing carrying it
            mk = sig[off[O_FFM] + j0 + 2]
            sig[off[O_FFM] + j0 + 1] = sig[off[O_FFM] + j0 + 1] + mk
            sig[off[O_TFF] + j0 + 1] = sig[off[O_TFF] + j0 + 1] + mk
        if coupled:         # T^T diag(J_m) T - diag(J_m): the knee motor turns with the swing
            e1, e2 = knee_inertia_coupling(sig[off[O_AREF] + j0 + 1], sig[off[O_AREF] + j0 + 2], P[P_JK + l])
            sig[off[O_FFI] + j0] = sig[off[O_FFI] + j0] + 0.0
            sig[off[O_FFI] + j0 + 1] = sig[off[O_FFI] + j0 + 1] + e1
            sig[off[O_FFI] + j0 + 2] = sig[off[O_FFI] + j0 + 2] + e2
            sig[off[O_TFF] + j0] = sig[off[O_TFF] + j0] + 0.0
            sig[off[O_TFF] + j0 + 1] = sig[off[O_TFF] + j0 + 1] + e1
            sig[off[O_TFF] + j0 + 2] = sig[off[O_TFF] + j0 + 2] + e2
        # compliance law, paper eq. (9) with eqs. (10)-(12)
        ox = off[O_XDES] + j0
        ov = off[O_XDDES] + j0
        (e0, e1, e2, ed0, ed1, ed2, r_des, rdot_des, e_r, edot_r, k_des, kv, k_d, ts0, ts1, ts2, td0, td1, td2,
         lok) = compliance_leg(sig[ox], sig[ox + 1], sig[ox + 2], sig[ov], sig[ov + 1], sig[ov + 2], px, py, pz,
                               xd0, xd1, xd2, 0.0, j01, j02, j10, j11, j12, j20, j21, j22, rr, rd, s0, c0, sd, w0,
                               P, P_ST_KIND, use_wc, use_cap, P[P_CAP + l], P[P_KW + l], k_span)
        if not lok:
            ok_wire = False
        sig[off[O_RDES] + l] = r_des
        sig[off[O_ER] + l] = e_r
        sig[off[O_EDR] + l] = edot_r
        W[W_KDES + l] = k_des
        sig[off[O_KVS] + l] = kv
        sig[off[O_KD] + l] = k_d
        o = off[O_TSPR] + j0
        sig[o] = ts0
        sig[o + 1] = ts1
        sig[o + 2] = ts2
        o = off[O_TDMP] + j0
        sig[o] = td0
        sig[o + 1] = td1
        sig[o + 2] = td2
        W[W_TAU_LAW + j0] = ts0 + td0
        W[W_TAU_LAW + j0 + 1] = ts1 + td1
        W[W_TAU_LAW + j0 + 2] = ts2 + td2
    for i in range(12):
        sig[off[O_DQL] + i] = dql[i]
    return OK if ok_wire else ERR_WIRE


@njit
def outer_post(sig, off, P, W, f, has_f, q_m, dq_m, contact, start, quat, gyro, tau_out):
    """Part B of one outer tick, after the task-force callback: ``tau_task = J^T f``,
    ``tau_ref = tau_law + tau_alpha + tau_task`` clamped per joint (decoupled drive) or per
    motor through the knee drive (:func:`scitdog_cli.model.transmission.clamp_motor_torques`)
    into ``tau_out``, and the remaining /outer signals."""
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
            m0, m1, m2, t0, t1, t2 = clamp_motor_torques(tau_out[j], tau_out[j + 1], tau_out[j + 2], tm_max, True)
            tau_out[j] = t0
            tau_out[j + 1] = t1
            tau_out[j + 2] = t2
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


@njit
def outer_tick(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s,
               tau_out):
    """:func:`outer_pre` then :func:`outer_post` without a task force: the whole outer tick in
    one call. Returns the code of :func:`outer_pre` (``tau_out`` is written only if OK)."""
    rc = outer_pre(sig, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, contact, prev, start, xdd, R, t_s)
    if rc != OK:
        return rc
    outer_post(sig, off, P, W, xdd, False, q_m, dq_m, contact, start, quat, gyro, tau_out)
    return OK
