"""The 1 kHz outer loop: the paper's Fig. 3 wired together, backend-agnostic.

Per cycle, from what the robot measures (motor-side encoders, IMU, contact switches):

1. reference foot trajectory ``x_des, xd_des, xdd_des`` (CPG / radial sine / hold), and the
   joint references ``theta_ref, omega_ref, alpha_ref`` by inverse kinematics;
2. load-velocity estimate through the wire, paper eq. (8) (re-initialised at stance start);
3. feed-forward, paper eq. (7): inertia x alpha_ref, motor and load friction, Coriolis, gravity
   of the legs, plus an optional task force ``J^T f`` (the impact experiment's push);
4. active compliance/impedance, paper eq. (9), with the gain schedules of eqs. (10)-(12);
5. ``tau_ref = tau_compliance + tau_alpha``, clamped to the torque limit, to the inner loop.

The compliance law uses the motor-side encoder angles and velocities, as on the robot
(collocated feedback); the load-velocity estimate feeds the load-friction compensation, as in
the paper. Every intermediate signal is kept in :attr:`sig` (preallocated, overwritten each
tick) so the runner can log it without the controller knowing about logging.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import N_JOINTS, N_LEGS
from ..config.spec import to_plain
from ..interfaces import Action, Observation
from ..model.kernel_cache import AVAILABLE, njit
from ..model.kinematics import (
    JointReferences,
    LegGeometry,
    joint_acceleration_from_foot,  # noqa: F401  (re-exported)
    joint_velocity_from_foot,  # noqa: F401  (re-exported)
    radial_coefficients,
)
from ..model.leg_dynamics import LegMassModel, LegModelKinematics, coriolis_torque, gravity_torque  # noqa: F401
from ..model.motor_leg import MotorLegParams
from ..model.transmission import KneeDrive
from . import outer_tick as _ot
from .compliance import ComplianceLaw, radial_wire_stiffness
from .cpg import Hold
from .estimator import LoadVelocityEstimator
from .feedforward import FeedForward
from .gains import make_schedule, wire_compensation

G = 9.81   # only the default when a robot config has no sim.gravity_mps2

# The signals the outer loop produces each tick: name -> element count. This is the layout of
# the /outer MCAP channel (the logger builds its schema from it).
OUTER_FIELDS: tuple[tuple[str, int, str], ...] = (
    ("t_s", 1, "s"),
    ("x_des", 12, "m"), ("x", 12, "m"), ("xd_des", 12, "m/s"), ("xd", 12, "m/s"),
    ("r_des", 4, "m"), ("r", 4, "m"), ("e_r", 4, "m"), ("edot_r", 4, "m/s"),
    ("k_vs", 4, "N/m"), ("k_d", 4, "N s/m"),
    ("q_ref", 12, "rad"), ("dq_ref", 12, "rad/s"), ("alpha_ref", 12, "rad/s^2"),
    ("q_motor", 12, "rad"), ("dq_motor", 12, "rad/s"), ("dq_load_est", 12, "rad/s"),
    ("tau_spring", 12, "Nm"), ("tau_damper", 12, "Nm"),
    ("tau_ff_inertia", 12, "Nm"), ("tau_ff_friction_motor", 12, "Nm"), ("tau_ff_friction_load", 12, "Nm"),
    ("tau_ff_coriolis", 12, "Nm"), ("tau_ff_gravity", 12, "Nm"), ("tau_task", 12, "Nm"), ("tau_ff", 12, "Nm"),
    ("tau_ref", 12, "Nm"), ("tau_applied", 12, "Nm"),
    ("f_task", 12, "N"), ("contact", 4, "1"), ("stance_start", 4, "1"),
    ("imu_quat", 4, "1"), ("imu_gyro", 3, "rad/s"),
    # the motors' own torque estimate (K_I x measured current): what a hardware log has of the loads
    ("tau_measured", 12, "Nm"),
)


#: Offsets of each field in :attr:`LegController.sig_vector` (the /outer row, float64).
OUTER_SLICES: dict[str, slice] = {}
_o = 0
for _name, _n, _ in OUTER_FIELDS:
    OUTER_SLICES[_name] = slice(_o, _o + _n)
    _o += _n
OUTER_SIZE = _o
del _o, _name, _n


def _signal_vector():
    """One float64 vector for every /outer signal and the name -> view dict over it."""
    vec = np.zeros(OUTER_SIZE)
    return vec, {name: vec[sl] for name, sl in OUTER_SLICES.items()}


def _quat_to_R(q_wxyz: np.ndarray, out: np.ndarray) -> np.ndarray:
    # Python floats: the same IEEE double operations as on numpy scalars, without their overhead
    w, x, y, z = q_wxyz.tolist()
    out.flat[:] = (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                   2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                   2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
    return out


@dataclass(frozen=True)
class ControllerSpec:
    """What the runner hands the outer loop: gains by schedule spec, compensation switches."""

    stiffness: dict
    damping: dict
    wire_compensation: bool = True
    span_damping: float = -1.0  # N s/m; negative: the damping schedule's midpoint

    @classmethod
    def from_config(cls, c) -> ControllerSpec:
        return cls(to_plain(c.stiffness), to_plain(c.damping), bool(c.wire_compensation), float(c.span_damping))


class LegController:
    """Outer-loop controller for the four legs (paper Fig. 3).

    ``trajectory`` is any object with ``evaluate(t_s, pos_out, vel_out, acc_out)`` filling
    (4, 3) foot references relative to each hip in the body frame (see :mod:`.cpg`).
    ``task_force`` is an optional callable ``f(t_s, contact, R, x, xd, gyro) -> (4, 3)`` foot
    force the legs should exert on the ground (body frame), added as ``J^T f`` to the
    feed-forward; it gets the IMU attitude ``R`` (body to world), this tick's encoder foot
    positions ``x`` and velocities ``xd`` ((4, 3), hip frame) and the gyro.
    """

    def __init__(self, robot, spec: ControllerSpec, trajectory, *, task_force=None,
                 gravity_ff: bool = True, torque_limit_Nm: float | None = None):
        self.robot = robot
        self.spec = spec
        self.geom = LegGeometry.from_robot(robot)
        self.mass = LegMassModel.from_robot(robot)
        self.mlp = MotorLegParams.from_robot(robot)
        self.dt_s = 1.0 / robot.outer_loop.rate_hz
        self.traj = trajectory
        self.task_force = task_force
        self.gravity_ff = gravity_ff
        self.tau_max = float(torque_limit_Nm if torque_limit_Nm is not None else robot.motor.max_torque_Nm)
        # the torque limit is per MOTOR: with the knee motor on the hip the swing motor carries
        # tau_swing - tau_knee (model/transmission.py), so the clamp is applied in motor space
        self.drive = KneeDrive.from_robot(robot)
        self._tau_m = np.zeros(N_JOINTS)
        self._inertia_extra = np.zeros(N_JOINTS)
        self._clamp_joint = np.inf if self.drive.coupled else self.tau_max

        q_nom = np.tile(np.asarray(robot.leg.stand_q_rad, float), (N_LEGS, 1))
        self.q_nominal = q_nom
        stiff = make_schedule(spec.stiffness)
        damp = make_schedule(spec.damping)
        span_d = None if spec.span_damping < 0 else spec.span_damping
        kw_cart = radial_wire_stiffness(robot.wire.K_w, self.geom, q_nom) if spec.wire_compensation else None
        # every /outer signal is a view into one vector (the logger copies it in one go); the
        # blocks below compute straight into those views
        self.sig_vector, self.sig = _signal_vector()
        s = self.sig
        # one kinematics evaluation per tick, shared by compliance, gravity and Coriolis terms
        self.kin = LegModelKinematics(self.geom, self.mass)
        self.law = ComplianceLaw(self.geom, stiff, damp, span_damping_const=span_d, K_w_cart=kw_cart,
                                 kinematics=self.kin,
                                 outputs={k: s[k] for k in ("e_r", "edot_r", "r_des", "k_vs", "k_d",
                                                            "tau_spring", "tau_damper")})
        self.est = LoadVelocityEstimator(self.mlp, dt_s=self.dt_s)
        self.ff = FeedForward(self.mlp, n=N_JOINTS, drive=self.drive)
        ff = self.ff
        ff.inertia_Nm, ff.friction_motor_Nm = s["tau_ff_inertia"], s["tau_ff_friction_motor"]
        ff.friction_load_Nm, ff.coriolis_Nm = s["tau_ff_friction_load"], s["tau_ff_coriolis"]
        ff.gravity_Nm, ff.total_Nm = s["tau_ff_gravity"], s["tau_ff"]
        self._tau_cor = s["tau_ff_coriolis"].reshape(N_LEGS, 3)
        self._tau_g = s["tau_ff_gravity"].reshape(N_LEGS, 3)
        self._x_des = s["x_des"].reshape(N_LEGS, 3)
        self._xd_des = s["xd_des"].reshape(N_LEGS, 3)
        self._xdd_des = np.zeros((N_LEGS, 3))
        self._x_sig = s["x"].reshape(N_LEGS, 3)
        self._xd_sig = s["xd"].reshape(N_LEGS, 3)
        self._tau_task = s["tau_task"].reshape(N_LEGS, 3)
        self._R = np.eye(3)
        self._RT = self._R.T
        self._g_world = np.array([0.0, 0.0, -float(getattr(robot.sim, "gravity_mps2", G))])
        self._g_body = np.zeros(3)
        self._prev_contact = np.zeros(N_LEGS, dtype=bool)
        self._not_prev = np.zeros(N_LEGS, dtype=bool)
        self._start = np.zeros(N_LEGS, dtype=bool)
        self._no_start = bytes(N_LEGS)
        self._knee_mask = np.zeros(N_JOINTS, dtype=bool)
        self._knee_mask[2::3] = True
        self._reset_mask = np.zeros(N_JOINTS, dtype=bool)
        self._action = Action()
        self._ref: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._ref_key = np.full((3 * N_LEGS, 3), np.nan)
        self._ref_key_bytes: bytes | None = None
        self._ref_stack = np.zeros((3 * N_LEGS, 3))
        self._ref_sig = (s["q_ref"], s["dq_ref"], s["alpha_ref"])
        self._zeros43 = np.zeros((N_LEGS, 3))
        self._joint_refs = JointReferences(self.geom)
        self._tail_off = np.array([OUTER_SLICES[k].start for k in (
            "tau_ref", "x", "xd", "r", "q_motor", "dq_motor", "dq_load_est", "contact", "stance_start",
            "imu_quat", "imu_gyro")], dtype=np.int64)
        self._head_off = np.array([OUTER_SLICES[k].start for k in ("q_ref", "dq_ref", "alpha_ref")], dtype=np.int64)
        self._law_tau_flat = self.law.tau.reshape(-1)
        if not np.shares_memory(self._law_tau_flat, self.law.tau):
            self.use_kernel = False
        self._fz = self._fused_setup() if AVAILABLE else None
        self._fz_obs: tuple | None = None

    def limit_torque(self, tau_max_Nm: float) -> None:
        """Bring-up mode: every motor's torque reference clamped to ``+-tau_max_Nm`` (never above
        the robot's limit); the clamp of step 5, in both the block path and the fused tick."""
        if not tau_max_Nm > 0:
            raise ValueError(f"torque limit must be > 0 Nm, got {tau_max_Nm!r}")
        self.tau_max = min(self.tau_max, float(tau_max_Nm))
        self._clamp_joint = np.inf if self.drive.coupled else self.tau_max
        self._fz = self._fused_setup() if AVAILABLE else None

    #: run the whole tick in :mod:`scitdog_cli.control.outer_tick` (one numba call, two around a task-force
    #: callback) when available and the configuration is supported; the block-by-block path
    #: below is the reference and the fallback (same results to rounding, tests/control/test_kernels.py)
    use_fused = AVAILABLE

    def _fused_setup(self):
        """The fused tick's parameter vector, work vector and offsets (None: not supported)."""
        F = _ot
        P = np.zeros(F.P_SIZE)
        g, m, mlp, law = self.geom, self.mass, self.mlp, self.law
        sched = [sc.kernel_params for sc in (law.stiffness, law.damping)]      # control/gains.py
        eps = float(mlp.coulomb_eps_radps)
        if self.est.hold != "zoh" or not eps > 0.0 or m.masses_kg.size != 4:
            return None
        P[F.P_ST_KIND:F.P_ST_3 + 1] = sched[0]
        P[F.P_DA_KIND:F.P_DA_3 + 1] = sched[1]
        P[F.P_L1], P[F.P_L2], P[F.P_D] = g.l1_m, g.l2_m, g.span_offset_m
        P[F.P_CR2], P[F.P_CR0], P[F.P_CRD] = radial_coefficients(g.l1_m, g.l2_m)
        mk = m.masses_kg
        P[F.P_MA], P[F.P_MB], P[F.P_MSD:F.P_MSD + 4] = m.weighted_point
        P[F.P_G] = -self._g_world[2]
        P[F.P_EPS] = eps
        P[F.P_GRAV_FF] = float(bool(self.gravity_ff))
        P[F.P_COUPLED] = float(self.drive.coupled)
        P[F.P_CLAMP_JOINT], P[F.P_TAU_MAX] = self._clamp_joint, self.tau_max
        P[F.P_KSPAN] = law.span_damping_const
        P[F.P_SIDE:F.P_SIDE + 4] = g.side
        P[F.P_SD:F.P_SD + 4] = g.side_d_m
        if law.K_w_cart is not None:
            P[F.P_USE_WC] = 1.0
            P[F.P_KW:F.P_KW + 4] = law.K_w_cart
            if not np.isfinite(law.stiffness.bounds()[1]):       # ComplianceLaw: k_des <= K_w / 2
                P[F.P_USE_CAP] = 1.0
                P[F.P_CAP:F.P_CAP + 4] = 0.5 * law.K_w_cart
        P[F.P_JK:F.P_JK + 4] = np.asarray(mlp.J_m, float).reshape(-1, 3)[:, 2]
        P[F.P_MASS:F.P_MASS + 4], P[F.P_AM:F.P_AM + 4], P[F.P_BM:F.P_BM + 4] = mk, m.a_m, m.b_m
        n = N_JOINTS
        for o, v in ((F.P_JFF, mlp.J_m + mlp.J_l), (F.P_CFM, mlp.tau_cfm), (F.P_CFL, mlp.tau_cfl),
                     (F.P_BMV, mlp.B_m), (F.P_BLV, mlp.B_l)):
            P[o:o + n] = np.broadcast_to(np.asarray(v, float), (n,))
        coef, state, shift = self.est.zoh_arrays()
        P[F.P_SHIFT:F.P_SHIFT + n] = shift
        off = np.array([OUTER_SLICES[k].start for k in F.OUTER_OFFSET_FIELDS], dtype=np.int64)
        return {"P": P, "W": np.zeros(F.W_SIZE), "off": off, "coef": coef, "state": state}

    def _fused_ok(self, obs) -> bool:
        """The observation's arrays are what the compiled tick takes (checked once per object)."""
        k = self._fz_obs
        if (k is not None and obs is k[0] and obs.q_motor is k[1] and obs.dq_motor is k[2]
                and obs.tau_measured_Nm is k[3] and obs.imu_quat is k[4] and obs.imu_gyro is k[5]
                and obs.foot_contact is k[6]):
            return True
        arrs = (obs.q_motor, obs.dq_motor, obs.tau_measured_Nm, obs.imu_quat, obs.imu_gyro)
        ok = (all(type(a) is np.ndarray and a.dtype == np.float64 and a.ndim == 1 and a.flags.c_contiguous
                  for a in arrs)
              and obs.q_motor.shape == obs.dq_motor.shape == obs.tau_measured_Nm.shape == (N_JOINTS,)
              and obs.imu_quat.shape == (4,) and obs.imu_gyro.shape == (3,)
              and type(obs.foot_contact) is np.ndarray and obs.foot_contact.dtype == np.bool_
              and obs.foot_contact.shape == (N_LEGS,))
        self._fz_obs = (obs,) + arrs + (obs.foot_contact,) if ok else None
        return ok

    def _step_fused(self, obs: Observation, t_s: float) -> Action:
        fz = self._fz
        assert fz is not None               # step takes this path only with the fused set-up
        sv = self.sig_vector
        sv.fill(0.0)
        self.traj.evaluate(t_s, self._x_des, self._xd_des, self._xdd_des)
        out = self._action.tau_ref_Nm
        contact = obs.foot_contact
        if self.task_force is None:
            rc = _ot.outer_tick(sv, fz["off"], fz["P"], fz["W"], fz["coef"], fz["state"], obs.q_motor,
                                   obs.dq_motor, obs.tau_measured_Nm, obs.imu_quat, obs.imu_gyro, contact,
                                   self._prev_contact, self._start, self._xdd_des, self._R, float(t_s), out)
            if rc != _ot.OK:
                self._fused_error(rc)
            return self._action
        rc = _ot.outer_pre(sv, fz["off"], fz["P"], fz["W"], fz["coef"], fz["state"], obs.q_motor, obs.dq_motor,
                              obs.tau_measured_Nm, obs.imu_quat, obs.imu_gyro, contact, self._prev_contact,
                              self._start, self._xdd_des, self._R, float(t_s))
        if rc != _ot.OK:
            self._fused_error(rc)
        # the foot positions and velocities of this tick are in the /outer signals already
        f = self.task_force(t_s, contact, self._R, self._x_sig, self._xd_sig, obs.imu_gyro)
        if not (type(f) is np.ndarray and f.dtype == np.float64 and f.shape == (N_LEGS, 3) and f.flags.c_contiguous):
            f = np.ascontiguousarray(np.reshape(f, (N_LEGS, 3)), dtype=float)
        _ot.outer_post(sv, fz["off"], fz["P"], fz["W"], f, True, obs.q_motor, obs.dq_motor, contact, self._start,
                          obs.imu_quat, obs.imu_gyro, out)
        return self._action

    def segment_arrays(self, obs: Observation) -> dict | None:
        """What a compiled run segment (:mod:`scitdog_cli.engine.segment`) needs to run this
        controller's ticks itself (:func:`~scitdog_cli.control.outer_tick.outer_pre`, the task
        force, :func:`~scitdog_cli.control.outer_tick.outer_post`), or None: not the fused
        tick, a trajectory other than a hold (its feet at ``x_nominal``), or a task force
        without a compiled form (``compiled()`` giving the
        :func:`~scitdog_cli.experiments.protocol.push_force` vector). The arrays are the
        controller's own, written in place."""
        fz = self._fz
        if not (self.use_fused and fz is not None and self._fused_ok(obs)):
            return None
        if not isinstance(self.traj, Hold):
            return None
        nominal = self.traj.nominal_foot
        tf = None
        if self.task_force is not None:
            get = getattr(self.task_force, "compiled", None)
            tf = get() if get is not None else None
            if tf is None:
                return None
        return {"sv": self.sig_vector, "off": fz["off"], "P": fz["P"], "W": fz["W"], "coef": fz["coef"],
                "state": fz["state"], "prev": self._prev_contact, "start": self._start, "xdd": self._xdd_des,
                "R": self._R, "out": self._action.tau_ref_Nm, "x_nominal": np.ascontiguousarray(nominal, dtype=float),
                "o_applied": int(OUTER_SLICES["tau_applied"].start), "TF": tf}

    def raise_fused_error(self, rc: int) -> None:
        """Raise the error of a fused tick that returned ``rc`` (as :meth:`step` would)."""
        self._fused_error(rc)

    def _fused_error(self, rc: int) -> None:
        """Raise the owner's error for a fused tick that could not finish."""
        fz = self._fz
        assert fz is not None
        if rc == _ot.ERR_WIRE:            # paper eq. (10): K_des >= K_w
            k = fz["W"][_ot.W_KDES:_ot.W_KDES + N_LEGS].copy()
            wire_compensation(k, fz["P"][_ot.P_KW:_ot.P_KW + N_LEGS].copy(), out=k)   # K_w_cart
        raise RuntimeError(f"fused outer tick failed with code {rc}")  # pragma: no cover

    #: run the end of :meth:`step` (torque sum, clamp, signal copies) in
    #: :func:`controller_tail` (numba) when available; the numpy code is
    #: the reference and the fallback (same results)
    use_kernel = AVAILABLE

    def _ref_cached(self) -> bool:
        """True if the foot reference is unchanged since the last IK (holding still)."""
        k = self._ref_stack
        k[:N_LEGS] = self._x_des
        k[N_LEGS:2 * N_LEGS] = self._xd_des
        k[2 * N_LEGS:] = self._xdd_des
        if self._ref is None:
            return False
        # the same answer as np.array_equal(k, key): equal bytes and no NaN in the key imply it
        if self._ref_key_bytes is not None and k.tobytes() == self._ref_key_bytes:
            return True
        return np.array_equal(k, self._ref_key)

    # ------------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> None:
        self.est.reset(obs.dq_motor)
        self._prev_contact[:] = obs.foot_contact
        self.sig_vector.fill(0.0)

    def step(self, obs: Observation, t_s: float) -> Action:
        if self.use_fused and self._fz is not None and self._fused_ok(obs):
            return self._step_fused(obs, t_s)
        s = self.sig
        self.sig_vector.fill(0.0)     # zero the command struct every tick (no stale values)
        s["t_s"][0] = t_s
        np.copyto(s["tau_measured"], obs.tau_measured_Nm)
        q = obs.q_motor.reshape(N_LEGS, 3)
        dq = obs.dq_motor.reshape(N_LEGS, 3)

        # 1. reference trajectory and joint references
        self.traj.evaluate(t_s, self._x_des, self._xd_des, self._xdd_des)
        if not self._ref_cached():
            try:
                # IK + joint_velocity_from_foot + joint_acceleration_from_foot, one Jacobian
                q_ref, dq_ref, alpha_ref = self._joint_refs.compute(self._x_des, self._xd_des, self._xdd_des)
            except (ValueError, np.linalg.LinAlgError):
                q_ref, dq_ref, alpha_ref = q.copy(), np.zeros_like(q), np.zeros_like(q)
            self._ref = (q_ref, dq_ref, alpha_ref)
            np.copyto(self._ref_key, self._ref_stack)
            self._ref_key_bytes = None if np.isnan(self._ref_key).any() else self._ref_key.tobytes()
        assert self._ref is not None        # _ref_cached is False until the first IK
        q_ref, dq_ref, alpha_ref = self._ref
        sq, sdq, salpha = self._ref_sig
        contact = obs.foot_contact
        start = self._start
        if self.use_kernel and q_ref.shape == dq_ref.shape == alpha_ref.shape == (N_LEGS, 3) \
                and contact.dtype == np.bool_ and contact.shape == (N_LEGS,):
            if controller_head(self.sig_vector, self._head_off, q_ref, dq_ref, alpha_ref, contact,
                                        self._prev_contact, self._not_prev, start):
                mask = self._reset_mask
                np.copyto(mask.reshape(N_LEGS, 3), start[:, None])
                mask &= self._knee_mask
                self.est.reset(obs.dq_motor, mask=mask)
        else:
            self._head_numpy(obs, q_ref, dq_ref, alpha_ref)
        dq_l = self.est.step(obs.dq_motor)
        self._step_rest(obs, t_s, q, dq, salpha, contact, start, dq_l)
        return self._action

    def _head_numpy(self, obs, q_ref, dq_ref, alpha_ref) -> None:
        sq, sdq, salpha = self._ref_sig
        np.copyto(sq, q_ref.ravel())
        np.copyto(sdq, dq_ref.ravel())
        np.copyto(salpha, alpha_ref.ravel())

        # 2. load-velocity estimate, paper eq. (8); re-initialised at each stance start
        contact = obs.foot_contact
        start = self._start
        np.logical_not(self._prev_contact, out=self._not_prev)
        np.logical_and(contact, self._not_prev, out=start)
        if start.tobytes() != self._no_start:
            mask = self._reset_mask
            np.copyto(mask.reshape(N_LEGS, 3), start[:, None])
            mask &= self._knee_mask
            self.est.reset(obs.dq_motor, mask=mask)
        np.copyto(self._prev_contact, contact)

    def _step_rest(self, obs, t_s, q, dq, salpha, contact, start, dq_l) -> None:
        s = self.sig

        # kinematics of the cycle (foot, mass-weighted point, link masses): computed once
        kin = self.kin
        kin.update(q, dq)

        # 3. feed-forward, paper eq. (7)
        _quat_to_R(obs.imu_quat, self._R)
        np.dot(self._RT, self._g_world, out=self._g_body)
        if self.gravity_ff:
            tau_g = kin.gravity_torque(self._g_body, self._tau_g)
        else:
            tau_g = self._zeros43
        tau_cor = kin.coriolis_torque(self._tau_cor)
        tau_alpha = self.ff.compute(salpha, obs.dq_motor, dq_l, tau_cor.ravel(), tau_g.ravel())
        if self.drive.coupled:    # the knee motor on the hip turns with the swing: T^T J_m T
            extra = self.drive.motor_inertia_coupling(salpha, self.mlp.J_m, self._inertia_extra)
            s["tau_ff_inertia"] += extra
            tau_alpha += extra

        # 4. compliance/impedance, paper eq. (9), on the kinematics updated above
        law = self.law
        law.compute_shared(self._x_des, self._xd_des)

        # task force (impact push), J^T f through the feed-forward path
        tau_task = s["tau_task"]
        if self.task_force is not None:
            f = self.task_force(t_s, contact, self._R, law.x, law.xd, obs.imu_gyro)
            s["f_task"][:] = f.ravel()
            np.einsum("lij,li->lj", law.J, f, out=self._tau_task)

        # 5. torque reference and clamp, and the remaining signals for the log
        if self.use_kernel:
            controller_tail(self.sig_vector, self._tail_off, self._law_tau_flat, tau_alpha, tau_task,
                                     self._clamp_joint, self._action.tau_ref_Nm, law.x, law.xd, law.r, obs.q_motor,
                                     obs.dq_motor, dq_l, contact, start, obs.imu_quat, obs.imu_gyro)
            self._clamp_motors()
            return
        tau = s["tau_ref"]
        np.add(law.tau.ravel(), tau_alpha, out=tau)
        tau += tau_task
        out = self._action.tau_ref_Nm
        np.minimum(tau, self._clamp_joint, out=out)          # = np.clip, without its wrapper's cost
        np.maximum(out, -self._clamp_joint, out=out)
        self._clamp_motors()

        # signals for the log (the rest were computed in place)
        np.copyto(self._x_sig, law.x)
        np.copyto(self._xd_sig, law.xd)
        np.copyto(s["r"], law.r)
        np.copyto(s["q_motor"], obs.q_motor)
        np.copyto(s["dq_motor"], obs.dq_motor)
        np.copyto(s["dq_load_est"], dq_l)
        np.copyto(s["contact"], contact)
        np.copyto(s["stance_start"], start)
        np.copyto(s["imu_quat"], obs.imu_quat)
        np.copyto(s["imu_gyro"], obs.imu_gyro)

    def _clamp_motors(self) -> None:
        """Coupled knee drive: clamp the motor torques ``T^-T tau`` and map back (``T^T``)."""
        if not self.drive.coupled:
            return
        out, tm = self._action.tau_ref_Nm, self._tau_m
        self.drive.joint_torque_to_motor(out, out=tm)
        np.minimum(tm, self.tau_max, out=tm)
        np.maximum(tm, -self.tau_max, out=tm)
        self.drive.motor_torque_to_joint(tm, out=out)

    def record_applied(self, applied: Action) -> None:
        self.sig["tau_applied"][:] = applied.tau_ref_Nm


class TorqueSineController:
    """Outer loop of the PI torque experiment (paper Fig. 7): a sinusoidal torque reference on
    one joint, zero elsewhere; no compliance law (the joint is locked)."""

    def __init__(self, joint: int, freq_hz: float, amplitude_Nm: float, offset_Nm: float = 0.0):
        self.joint, self.freq_hz, self.amp, self.offset = joint, freq_hz, amplitude_Nm, offset_Nm
        self.tau_max = float("inf")
        self.sig_vector, self.sig = _signal_vector()
        self._action = Action()

    def reset(self, obs: Observation) -> None:
        pass

    def limit_torque(self, tau_max_Nm: float) -> None:
        """Bring-up mode: the reference clamped to ``+-tau_max_Nm``."""
        self.tau_max = min(self.tau_max, float(tau_max_Nm))

    def step(self, obs: Observation, t_s: float) -> Action:
        self.sig_vector.fill(0.0)
        self.sig["t_s"][0] = t_s
        self._action.tau_ref_Nm[:] = 0.0
        tau = self.offset + self.amp * np.sin(2 * np.pi * self.freq_hz * t_s)
        self._action.tau_ref_Nm[self.joint] = min(self.tau_max, max(-self.tau_max, tau))
        self.sig["tau_ref"][:] = self._action.tau_ref_Nm
        self.sig["q_motor"][:] = obs.q_motor
        self.sig["dq_motor"][:] = obs.dq_motor
        self.sig["contact"][:] = obs.foot_contact
        self.sig["imu_quat"][:] = obs.imu_quat
        self.sig["imu_gyro"][:] = obs.imu_gyro
        self.sig["tau_measured"][:] = obs.tau_measured_Nm
        return self._action

    def record_applied(self, applied: Action) -> None:
        self.sig["tau_applied"][:] = applied.tau_ref_Nm


# ----------------------------------------------------------------------------- compiled kernels
# the block path's bookkeeping (the fused tick does the same in control/outer_tick.py)

@njit
def controller_tail(sig, off, law_tau, tau_alpha, tau_task, tau_max, out, x, xd, r, q_m, dq_m, dql,
                     contact, start, quat, gyro):
    """The end of :meth:`LegController.step`: ``tau_ref = law.tau + tau_alpha + tau_task``
    clamped to +-tau_max into ``out``, and the remaining /outer signals copied into ``sig``
    (``off``: start offsets of tau_ref, x, xd, r, q_motor, dq_motor, dq_load_est, contact,
    stance_start, imu_quat, imu_gyro)."""
    o_tau = off[0]
    hi = tau_max
    lo = -tau_max
    for i in range(law_tau.shape[0]):
        t = law_tau[i] + tau_alpha[i]
        t = t + tau_task[i]
        sig[o_tau + i] = t
        v = t
        if not (v <= hi or v != v):            # np.minimum then np.maximum, NaN propagating
            v = hi
        if not (v >= lo or v != v):
            v = lo
        out[i] = v
    nl = x.shape[0]
    for l in range(nl):
        for j in range(3):
            sig[off[1] + 3 * l + j] = x[l, j]
            sig[off[2] + 3 * l + j] = xd[l, j]
        sig[off[3] + l] = r[l]
        sig[off[7] + l] = 1.0 if contact[l] else 0.0
        sig[off[8] + l] = 1.0 if start[l] else 0.0
    for i in range(q_m.shape[0]):
        sig[off[4] + i] = q_m[i]
        sig[off[5] + i] = dq_m[i]
        sig[off[6] + i] = dql[i]
    for i in range(quat.shape[0]):
        sig[off[9] + i] = quat[i]
    for i in range(gyro.shape[0]):
        sig[off[10] + i] = gyro[i]


@njit
def controller_head(sig, off, q_ref, dq_ref, alpha_ref, contact, prev, not_prev, start):
    """Step 1-2 bookkeeping of :meth:`LegController.step`: the joint references into ``sig``
    (``off``: start offsets of q_ref, dq_ref, alpha_ref), ``start = contact & ~prev``,
    ``prev = contact``. Returns True if some leg starts a stance."""
    for l in range(q_ref.shape[0]):
        for j in range(3):
            sig[off[0] + 3 * l + j] = q_ref[l, j]
            sig[off[1] + 3 * l + j] = dq_ref[l, j]
            sig[off[2] + 3 * l + j] = alpha_ref[l, j]
    any_start = False
    for l in range(contact.shape[0]):
        c = contact[l]
        npv = not prev[l]
        not_prev[l] = npv
        s = c and npv
        start[l] = s
        if s:
            any_start = True
        prev[l] = c
    return any_start
