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
from ..backends.base import Action, Observation
from ..config.spec import to_plain
from ..model.kinematics import LegGeometry, LegKinematics, foot_position, inverse_kinematics
from ..model.kinematics import joint_acceleration_from_foot, joint_velocity_from_foot
from ..model.leg_dynamics import LegMassModel, coriolis_torque, gravity_torque
from ..model.motor_leg import MotorLegParams
from .compliance import ComplianceLaw, radial_wire_stiffness
from .estimator import LoadVelocityEstimator
from .feedforward import FeedForward
from .gains import make_schedule

G = 9.81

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
)


def _quat_to_R(q_wxyz: np.ndarray, out: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    out[0, 0] = 1 - 2 * (y * y + z * z); out[0, 1] = 2 * (x * y - w * z); out[0, 2] = 2 * (x * z + w * y)
    out[1, 0] = 2 * (x * y + w * z); out[1, 1] = 1 - 2 * (x * x + z * z); out[1, 2] = 2 * (y * z - w * x)
    out[2, 0] = 2 * (x * z - w * y); out[2, 1] = 2 * (y * z + w * x); out[2, 2] = 1 - 2 * (x * x + y * y)
    return out


@dataclass(frozen=True)
class ControllerSpec:
    """What the runner hands the outer loop: gains by schedule spec, compensation switches."""

    stiffness: dict
    damping: dict
    wire_compensation: bool = True
    span_damping: float = -1.0  # N s/m; negative: the damping schedule's midpoint

    @classmethod
    def from_config(cls, c) -> "ControllerSpec":
        return cls(to_plain(c.stiffness), to_plain(c.damping), bool(c.wire_compensation), float(c.span_damping))


class LegController:
    """Outer-loop controller for the four legs (paper Fig. 3).

    ``trajectory`` is any object with ``evaluate(t_s, pos_out, vel_out, acc_out)`` filling
    (4, 3) foot references relative to each hip in the body frame (see :mod:`.cpg`).
    ``task_force`` is an optional callable ``f(t_s, contact) -> (4, 3)`` foot force the legs
    should exert on the ground (body frame), added as ``J^T f`` to the feed-forward.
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

        q_nom = np.tile(np.asarray(robot.leg.stand_q_rad, float), (N_LEGS, 1))
        self.q_nominal = q_nom
        stiff = make_schedule(spec.stiffness)
        damp = make_schedule(spec.damping)
        span_d = None if spec.span_damping < 0 else spec.span_damping
        kw_cart = radial_wire_stiffness(robot.wire.K_w, self.geom, q_nom) if spec.wire_compensation else None
        self.law = ComplianceLaw(self.geom, stiff, damp, span_damping_const=span_d, K_w_cart=kw_cart)
        self.est = LoadVelocityEstimator(self.mlp, dt_s=self.dt_s)
        self.ff = FeedForward(self.mlp, n=N_JOINTS)
        self.kin = LegKinematics(self.geom)

        self.sig = {name: np.zeros(n) for name, n, _ in OUTER_FIELDS}
        self._x_des = np.zeros((N_LEGS, 3))
        self._xd_des = np.zeros((N_LEGS, 3))
        self._xdd_des = np.zeros((N_LEGS, 3))
        self._R = np.eye(3)
        self._g_body = np.zeros(3)
        self._prev_contact = np.zeros(N_LEGS, dtype=bool)
        self._knee_mask = np.zeros(N_JOINTS, dtype=bool)
        self._knee_mask[2::3] = True
        self._action = Action()
        self._ref = None
        self._ref_key = np.full((3 * N_LEGS, 3), np.nan)
        self._ref_stack = np.zeros((3 * N_LEGS, 3))

    def _ref_cached(self) -> bool:
        """True if the foot reference is unchanged since the last IK (holding still)."""
        k = self._ref_stack
        k[:N_LEGS] = self._x_des; k[N_LEGS:2 * N_LEGS] = self._xd_des; k[2 * N_LEGS:] = self._xdd_des
        return self._ref is not None and np.array_equal(k, self._ref_key)

    # ------------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> None:
        self.est.reset(obs.dq_motor)
        self._prev_contact[:] = obs.foot_contact
        for v in self.sig.values():
            v[:] = 0.0

    def step(self, obs: Observation, t_s: float) -> Action:
        s = self.sig
        for v in s.values():          # zero the command struct every tick (no stale values)
            v.fill(0.0)
        s["t_s"][0] = t_s
        q = obs.q_motor.reshape(N_LEGS, 3)
        dq = obs.dq_motor.reshape(N_LEGS, 3)

        # 1. reference trajectory and joint references
        self.traj.evaluate(t_s, self._x_des, self._xd_des, self._xdd_des)
        if not self._ref_cached():
            try:
                q_ref = inverse_kinematics(self._x_des, self.geom)
                dq_ref = joint_velocity_from_foot(q_ref, self._xd_des, self.geom)
                alpha_ref = joint_acceleration_from_foot(q_ref, dq_ref, self._xdd_des, self.geom)
            except (ValueError, np.linalg.LinAlgError):
                q_ref, dq_ref, alpha_ref = q.copy(), np.zeros_like(q), np.zeros_like(q)
            self._ref = (q_ref, dq_ref, alpha_ref)
            np.copyto(self._ref_key, np.concatenate((self._x_des, self._xd_des, self._xdd_des)))
        q_ref, dq_ref, alpha_ref = self._ref
        s["q_ref"][:] = q_ref.ravel()
        s["dq_ref"][:] = dq_ref.ravel()
        s["alpha_ref"][:] = alpha_ref.ravel()

        # 2. load-velocity estimate, paper eq. (8); re-initialised at each stance start
        contact = obs.foot_contact
        start = contact & ~self._prev_contact
        if start.any():
            mask = np.repeat(start, 3) & self._knee_mask
            self.est.reset(obs.dq_motor, mask=mask)
        self._prev_contact[:] = contact
        dq_l = self.est.step(obs.dq_motor)

        # 3. feed-forward, paper eq. (7)
        _quat_to_R(obs.imu_quat, self._R)
        np.dot(self._R.T, np.array([0.0, 0.0, -G]), out=self._g_body)
        tau_g = gravity_torque(q, self._g_body, self.mass) if self.gravity_ff else np.zeros((N_LEGS, 3))
        tau_cor = coriolis_torque(q, dq, self.mass)
        tau_alpha = self.ff.compute(alpha_ref.ravel(), obs.dq_motor, dq_l, tau_cor.ravel(), tau_g.ravel())

        # 4. compliance/impedance, paper eq. (9)
        law = self.law
        law.compute(q, dq, self._x_des, self._xd_des)

        # task force (impact push), J^T f through the feed-forward path
        tau_task = s["tau_task"]
        if self.task_force is not None:
            f = self.task_force(t_s, contact, self._R)
            s["f_task"][:] = f.ravel()
            tau_task[:] = np.einsum("lij,li->lj", law.J if hasattr(law, "J") else self.kin.J, f).ravel()

        # 5. torque reference and clamp
        tau = s["tau_ref"]
        np.add(law.tau.ravel(), tau_alpha, out=tau)
        tau += tau_task
        np.clip(tau, -self.tau_max, self.tau_max, out=self._action.tau_ref_Nm)

        # signals for the log
        s["x_des"][:] = self._x_des.ravel(); s["xd_des"][:] = self._xd_des.ravel()
        s["x"][:] = law.x.ravel(); s["xd"][:] = law.xd.ravel()
        s["e_r"][:] = law.e_r; s["edot_r"][:] = law.edot_r
        s["r"][:] = law.r if hasattr(law, "r") else 0.0
        s["r_des"][:] = law.r_des if hasattr(law, "r_des") else 0.0
        s["k_vs"][:] = law.k_vs; s["k_d"][:] = law.k_d
        s["q_motor"][:] = obs.q_motor; s["dq_motor"][:] = obs.dq_motor
        s["dq_load_est"][:] = dq_l
        s["tau_spring"][:] = law.tau_spring.ravel(); s["tau_damper"][:] = law.tau_damper.ravel()
        ff = self.ff
        s["tau_ff_inertia"][:] = ff.inertia_Nm; s["tau_ff_friction_motor"][:] = ff.friction_motor_Nm
        s["tau_ff_friction_load"][:] = ff.friction_load_Nm; s["tau_ff_coriolis"][:] = ff.coriolis_Nm
        s["tau_ff_gravity"][:] = ff.gravity_Nm; s["tau_ff"][:] = ff.total_Nm
        s["contact"][:] = contact; s["stance_start"][:] = start
        s["imu_quat"][:] = obs.imu_quat; s["imu_gyro"][:] = obs.imu_gyro
        return self._action

    def record_applied(self, applied: Action) -> None:
        self.sig["tau_applied"][:] = applied.tau_ref_Nm


class TorqueSineController:
    """Outer loop of the PI torque experiment (paper Fig. 7): a sinusoidal torque reference on
    one joint, zero elsewhere; no compliance law (the joint is locked)."""

    def __init__(self, joint: int, freq_hz: float, amplitude_Nm: float, offset_Nm: float = 0.0):
        self.joint, self.freq_hz, self.amp, self.offset = joint, freq_hz, amplitude_Nm, offset_Nm
        self.sig = {name: np.zeros(n) for name, n, _ in OUTER_FIELDS}
        self._action = Action()

    def reset(self, obs: Observation) -> None:
        pass

    def step(self, obs: Observation, t_s: float) -> Action:
        for v in self.sig.values():
            v.fill(0.0)
        self.sig["t_s"][0] = t_s
        self._action.tau_ref_Nm[:] = 0.0
        self._action.tau_ref_Nm[self.joint] = self.offset + self.amp * np.sin(2 * np.pi * self.freq_hz * t_s)
        self.sig["tau_ref"][:] = self._action.tau_ref_Nm
        self.sig["q_motor"][:] = obs.q_motor
        self.sig["dq_motor"][:] = obs.dq_motor
        self.sig["contact"][:] = obs.foot_contact
        self.sig["imu_quat"][:] = obs.imu_quat
        self.sig["imu_gyro"][:] = obs.imu_gyro
        return self._action

    def record_applied(self, applied: Action) -> None:
        self.sig["tau_applied"][:] = applied.tau_ref_Nm
