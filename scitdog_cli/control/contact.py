"""Foot contact from joint torques, for robots without foot sensors (SCIT Dog has an IMU only).

The foot force a leg exerts on the ground follows from the measured joint torques through the
leg Jacobian: ``tau_meas - tau_g = J^T f`` (quasi-static, legs light), so
``f = J^-T (tau_meas - tau_g)``; the ground pushes up on the foot with ``-f_z``. A leg is in
contact when that normal force exceeds ``on_N`` and leaves contact below ``off_N``
(hysteresis). Used by the CAN backend; the simulation offers contact switches instead.
"""
from __future__ import annotations

import numpy as np

from .. import N_LEGS
from ..model.kinematics import LegGeometry, foot_jacobian
from ..model.leg_dynamics import LegMassModel, gravity_torque


class TorqueContactEstimator:
    def __init__(self, robot, on_N: float = 20.0, off_N: float = 10.0):
        self.geom = LegGeometry.from_robot(robot)
        self.mass = LegMassModel.from_robot(robot)
        self.on_N, self.off_N = float(on_N), float(off_N)
        self.contact = np.zeros(N_LEGS, dtype=bool)
        self.normal_force_N = np.zeros(N_LEGS)
        self._g = np.array([0.0, 0.0, -9.81])

    def update(self, q_motor: np.ndarray, tau_measured: np.ndarray, g_body: np.ndarray | None = None) -> np.ndarray:
        q = np.asarray(q_motor, float).reshape(N_LEGS, 3)
        tau = np.asarray(tau_measured, float).reshape(N_LEGS, 3)
        g = self._g if g_body is None else g_body
        rhs = tau - gravity_torque(q, g, self.mass)
        J = foot_jacobian(q, self.geom)
        try:
            f = np.linalg.solve(np.transpose(J, (0, 2, 1)), rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return self.contact
        # body frame z is up for a level trunk; the ground's push on the foot is -f
        fn = -f[:, 2] if g_body is None else -(f @ (-g / np.linalg.norm(g)))
        self.normal_force_N[:] = fn
        self.contact[:] = np.where(self.contact, fn > self.off_N, fn > self.on_N)
        return self.contact
