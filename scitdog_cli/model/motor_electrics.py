"""Motor electrics: the winding as an RL circuit with back-EMF, and the bus-voltage limit.

Per motor, in the rotor (q-axis) frame and referred to the gearbox output (current in A,
speed ``omega`` in rad/s at the output)::

    L di/dt = v - R i - K_e omega,      tau = K_t i,      K_e = K_t = K_I (SI: V s/rad = Nm/A)

``K_I`` is the torque constant at the output (motor K_t x gear ratio), and the back-EMF
constant at the output is the same number (power balance ``K_t i omega = K_e omega i``).
The drive can put at most ``V_max = V_bus / sqrt(3)`` on the q axis (space-vector modulation,
amplitude-invariant dq transform). In steady state at full voltage the current is
``(V_max - K_e |omega|) / R``, so the torque available while the motor turns at ``omega`` in
the direction of the torque is the torque-speed line (:func:`available_torque_Nm`)::

    tau_avail(omega) = min(tau_max, K_t (V_max - K_e |omega|) / R)

with no-load speed ``V_max / K_e``.

Discretisation: over a physics step ``h`` the voltage and the speed are held, so the current
is exactly ``i(h) = i_ss + (i0 - i_ss) exp(-h R / L)`` with ``i_ss = (v - K_e omega) / R``;
the torque applied over the step is that of the step's mean current
``i_ss + (i0 - i_ss) (1 - exp(-h R/L)) L / (R h)`` (exact integral).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernel_cache import njit

__all__ = ["ElectricalParams", "MotorElectrics", "available_torque_Nm", "no_load_speed_radps"]


@dataclass(frozen=True)
class ElectricalParams:
    """R_ohm (winding, per phase), L_H (per phase), K_I_NmPerA (at the output), V_bus_V."""

    R_ohm: float
    L_H: float
    K_I_NmPerA: float
    V_bus_V: float

    def __post_init__(self):
        for f in self.__dataclass_fields__:
            v = float(getattr(self, f))
            if not v > 0:
                raise ValueError(f"ElectricalParams.{f} must be > 0, got {v}")
            object.__setattr__(self, f, v)

    @classmethod
    def from_robot(cls, robot) -> ElectricalParams:
        m = robot.motor
        return cls(R_ohm=float(m.winding_resistance_ohm), L_H=float(m.winding_inductance_H),
                   K_I_NmPerA=float(m.K_I_NmPerA), V_bus_V=float(m.bus_voltage_V))

    @property
    def V_max_V(self) -> float:
        """Largest q-axis voltage: ``V_bus / sqrt(3)`` (space-vector modulation)."""
        return self.V_bus_V / math.sqrt(3.0)

    @property
    def tau_e_s(self) -> float:
        """Electrical time constant ``L / R``."""
        return self.L_H / self.R_ohm


def no_load_speed_radps(p: ElectricalParams) -> float:
    """Output speed at which the back-EMF equals ``V_max`` (no torque left)."""
    return p.V_max_V / p.K_I_NmPerA


def available_torque_Nm(omega_radps, p: ElectricalParams, tau_max_Nm: float) -> np.ndarray:
    """Steady-state torque the motor can give while turning at ``omega`` (in the torque's direction)."""
    w = np.abs(np.asarray(omega_radps, float))
    return np.clip(p.K_I_NmPerA * (p.V_max_V - p.K_I_NmPerA * w) / p.R_ohm, 0.0, float(tau_max_Nm))


class MotorElectrics:
    """``n`` windings advanced by a fixed step ``h_s`` (exact for held voltage and speed)."""

    def __init__(self, p: ElectricalParams, n: int, h_s: float):
        self.p = p
        self.n = int(n)
        self.h_s = float(h_s)
        x = self.h_s * p.R_ohm / p.L_H
        self.E = math.exp(-x)                      # current decay over one step
        self.F = -math.expm1(-x) / x               # mean of the decay over the step
        self.inv_R = 1.0 / p.R_ohm
        self.K = p.K_I_NmPerA
        self.i_A = np.zeros(self.n)                # current at the end of the last step
        self.i_mean_A = np.zeros(self.n)           # mean current over the last step
        self._ss = np.zeros(self.n)
        self._d = np.zeros(self.n)

    def reset(self) -> None:
        self.i_A[:] = 0.0
        self.i_mean_A[:] = 0.0

    def advance(self, v_V, omega_radps) -> np.ndarray:
        """One step with voltage ``v`` and output speed ``omega`` held; returns the mean current."""
        n = self.n
        v = np.broadcast_to(np.asarray(v_V, dtype=float), (n,))
        w = np.broadcast_to(np.asarray(omega_radps, dtype=float), (n,))
        winding_array(v, w, self.K, self.inv_R, self.E, self.F, self.i_A, self.i_mean_A)
        return self.i_mean_A


# ----------------------------------------------------------------------------- compiled kernels

@njit
def winding_step(v, omega, K, inv_R, E, F, i):
    """One winding over one step with the voltage ``v`` and the speed ``omega`` held (exact):
    ``i_ss = (v - K omega) / R``, ``i+ = i_ss + (i - i_ss) E``, the step's mean current
    ``i_ss + (i - i_ss) F``: (i+, i_mean)."""
    ss = omega * K
    ss = v - ss
    ss = ss * inv_R
    d = i - ss
    im = d * F
    im = im + ss
    d = d * E
    return ss + d, im


@njit
def winding_array(v, omega, K, inv_R, E, F, i, i_mean):
    """:func:`winding_step` of every winding, in place in ``i`` and ``i_mean``."""
    for j in range(i.shape[0]):
        ij, im = winding_step(v[j], omega[j], K, inv_R, E, F, i[j])
        i_mean[j] = im
        i[j] = ij
