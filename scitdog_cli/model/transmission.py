"""The knee drive: motor angles <-> joint angles, velocities and torques (the one mapping).

SCIT Dog drives each knee through a steel wire from a motor that sits on the hip (the span
link, ``robot.leg.hip_mass_kg`` carries the swing and the knee motor). The wire's motor pulley
turns about the swing axis and its knee pulley is fixed to the shank; both pulleys are 20 mm
(robot.yaml, ``wire``), so the pulley ratio is 1. The wire then holds the shank's angle
*relative to the span link*: with the knee motor locked and the thigh swung by ``dq1``, the
knee's relative angle changes by ``-dq1``. Per leg, with ``theta`` the motor angles at the
gearbox output (what the encoders see) and ``q`` the joint angles (the knee's on the motor end
of the wire)::

    theta_span  = q_span
    theta_swing = q_swing
    theta_knee  = q_knee + c q_swing          c = 1: knee motor on the hip (as built)
                                               c = 0: knee motor on the thigh (decoupled)

i.e. ``theta = T q`` with ``T = [[1, 0, 0], [0, 1, 0], [0, c, 1]]``. Velocities map the same
way; torques by the principle of virtual work (``tau_theta . dtheta = tau_q . dq``)::

    tau_q = T^T tau_theta:   tau_q_swing = tau_theta_swing + c tau_theta_knee,  tau_q_knee = tau_theta_knee
    tau_theta = T^-T tau_q:  tau_theta_swing = tau_q_swing - c tau_q_knee

So with the knee motor on the hip, the swing motor carries the knee torque as well: holding
the knee costs the swing motor ``-tau_knee``. The motors' reflected inertias ``J_m`` (one per
motor) seen in joint space are ``T^T diag(J_m) T``: beyond the diagonal ``J_m`` of every joint,
swinging the hip also turns the knee motor (:meth:`KneeDrive.motor_inertia_coupling`). ``robot.leg.knee_drive`` (``hip`` | ``thigh``)
selects ``c``. The controller, the MuJoCo model (``backends/sim/mjcf.py``: the knee actuator
acts on the fixed tendon ``theta_knee = rotor + c swing``) and the CAN joint map use this
module and nothing else.

Arrays are joint-space ``(12,)`` (index ``3 leg + joint``) or ``(4, 3)``; every function takes
``out=`` (which may be the input itself) and allocates nothing then.
"""
from __future__ import annotations

import numpy as np

from .. import N_JOINTS, N_LEGS
from .kernel_cache import njit

__all__ = ["KneeDrive", "KNEE_DRIVES", "clamp", "clamp_motor_torques", "knee_inertia_coupling"]

#: ``robot.leg.knee_drive`` values -> coupling coefficient ``c``
KNEE_DRIVES = {"hip": 1.0, "thigh": 0.0}


class KneeDrive:
    """The motor <-> joint map of the four legs (see module docstring)."""

    def __init__(self, drive: str = "hip"):
        if drive not in KNEE_DRIVES:
            raise ValueError(f"knee drive must be one of {', '.join(KNEE_DRIVES)}, got {drive!r}")
        self.drive = drive
        self.c = float(KNEE_DRIVES[drive])
        self.coupled = self.c != 0.0

    @classmethod
    def from_robot(cls, robot) -> KneeDrive:
        return cls(str(getattr(robot.leg, "knee_drive", "hip")))

    # ------------------------------------------------------------------ matrices
    def matrix(self) -> np.ndarray:
        """``T`` (12, 12): ``theta = T q`` (and ``dtheta = T dq``)."""
        T = np.eye(N_JOINTS)
        for leg in range(N_LEGS):
            T[3 * leg + 2, 3 * leg + 1] = self.c
        return T

    # ------------------------------------------------------------------ maps
    @staticmethod
    def _views(x, out):
        x = np.asarray(x, dtype=float)
        if out is None:
            out = np.array(x, dtype=float)
        elif out is not x:
            np.copyto(out, x)
        xf = x.reshape(-1, 3)
        of = out.reshape(-1, 3)
        return xf, of, out

    def joint_to_motor(self, q, out=None) -> np.ndarray:
        """Joint angles (or velocities) -> motor angles (velocities): ``theta_knee = q_knee + c q_swing``."""
        xf, of, out = self._views(q, out)
        if self.coupled:
            np.add(xf[:, 2], xf[:, 1], out=of[:, 2])        # c = 1
        return out

    def motor_to_joint(self, theta, out=None) -> np.ndarray:
        """Motor angles (or velocities) -> joint angles: ``q_knee = theta_knee - c theta_swing``."""
        xf, of, out = self._views(theta, out)
        if self.coupled:
            np.subtract(xf[:, 2], xf[:, 1], out=of[:, 2])
        return out

    def joint_torque_to_motor(self, tau_q, out=None) -> np.ndarray:
        """Joint torques -> motor torques ``T^-T tau_q``: ``tau_swing_motor = tau_swing - c tau_knee``."""
        xf, of, out = self._views(tau_q, out)
        if self.coupled:
            np.subtract(xf[:, 1], xf[:, 2], out=of[:, 1])
        return out

    def motor_torque_to_joint(self, tau_theta, out=None) -> np.ndarray:
        """Motor torques -> joint torques ``T^T tau_theta``: ``tau_swing = tau_swing_motor + c tau_knee_motor``."""
        xf, of, out = self._views(tau_theta, out)
        if self.coupled:
            np.add(xf[:, 1], xf[:, 2], out=of[:, 1])
        return out

    def motor_inertia_coupling(self, alpha_q, J_m, out) -> np.ndarray:
        """The joint torques ``(T^T diag(J_m) T - diag(J_m)) alpha`` that the motors' inertia adds
        beyond each joint's own ``J_m alpha`` (``J_m`` per motor, (12,)): with the knee motor on
        the hip, ``J_m,knee (alpha_swing + alpha_knee)`` on the swing and ``J_m,knee alpha_swing``
        on the knee; zero for the thigh drive. ``out`` (12,) is written (no allocation)."""
        o = out.reshape(-1, 3)
        if not self.coupled:
            out[...] = 0.0
            return out
        a = np.asarray(alpha_q, dtype=float).reshape(-1, 3)
        jk = np.asarray(J_m, dtype=float).reshape(-1, 3)[:, 2]
        o[:, 0] = 0.0
        np.add(a[:, 1], a[:, 2], out=o[:, 1])             # knee_inertia_coupling's operations
        np.multiply(o[:, 1], jk, out=o[:, 1])
        np.multiply(a[:, 1], jk, out=o[:, 2])
        return out


# ----------------------------------------------------------------------------- compiled kernels

@njit
def clamp(v, hi):
    """``np.maximum(np.minimum(v, hi), -hi)`` (NaN propagating)."""
    if not (v <= hi or v != v):
        v = hi
    if not (v >= -hi or v != v):
        v = -hi
    return v


@njit
def clamp_motor_torques(t0, t1, t2, hi, coupled):
    """One leg's joint torques ``(t0, t1, t2)`` through the knee drive: the motor torques
    ``T^-T tau`` clamped to ``+-hi`` and the joint torques ``T^T`` of them:
    ``(m0, m1, m2, tau0, tau1, tau2)`` (the decoupled drive: each joint its own motor)."""
    m1 = t1 - t2 if coupled else t1
    m0 = clamp(t0, hi)
    m1 = clamp(m1, hi)
    m2 = clamp(t2, hi)
    return m0, m1, m2, m0, (m1 + m2 if coupled else m1), m2


@njit
def knee_inertia_coupling(a1, a2, jk):
    """:meth:`KneeDrive.motor_inertia_coupling` of one leg with the knee motor on the hip (the
    knee motor's inertia ``jk`` turns with the swing): the torques on swing and knee from the
    swing and knee accelerations ``a1``, ``a2``: (e1, e2)."""
    e1 = a1 + a2
    e1 = e1 * jk
    e2 = a1 * jk
    return e1, e2
