"""Load (knee) velocity estimate through the wire, paper eq. (8).

The knee's load velocity is not measured; the paper estimates it from the motor-side encoder
velocity through the wire-load dynamics (paper eq. (8))::

    omega_l(s) / omega_m(s) = K_w / (J_l s^2 + B_l s + K_w)

solved in closed form every control cycle with ``omega_m`` held constant over the cycle
(zero-order hold). We include the wire damper ``c_w`` of the plant (the paper has none)::

    omega_l(s) / omega_m(s) = (c_w s + K_w) / (J_l s^2 + (B_l + c_w) s + K_w)

which is exactly eq. (8) when ``c_w = 0`` (pass ``params.replace(c_w=0.0)`` for the paper's
literal form). Like eq. (8) it ignores the load's Coulomb friction and any external torque on
the load (gravity, ground): it is the free wire-load response to the motor motion.

State of each wired joint: ``x1 = omega_l``, ``x2 = domega_l/dt - (c_w/J_l) omega_m`` (the
shift absorbs the impulse that a step of the held ``omega_m`` gives the damper), so that::

    dx1/dt = x2 + (c_w/J_l) omega_m
    dx2/dt = -(K_w/J_l) x1 - ((B_l + c_w)/J_l) x2 + (K_w/J_l - (B_l + c_w) c_w / J_l^2) omega_m

discretised exactly (``expm`` of the augmented matrix, precomputed per joint). Rigid joints
(the hips): ``omega_l = omega_m`` exactly.

Timing: ``step(omega_m[k])`` holds ``omega_m[k]`` over one cycle and returns the load
velocity at the end of that cycle. Used at time ``t_k`` this is the "backward hold" estimate:
no lag behind the newest sample (for smooth motion it leads by dt/2).
"""
from __future__ import annotations

import functools

import numpy as np
import scipy.linalg

from scitdog_cli.model.kernel_cache import njit
from scitdog_cli.model.motor_leg import MotorLegParams

__all__ = ["LoadVelocityEstimator", "estimator_zoh", "estimator_reset"]


@functools.lru_cache(maxsize=256)
def _discretised(K: float, c: float, J: float, B: float, dt_s: float) -> np.ndarray:
    """``expm(M dt)`` of the estimator's augmented model for one joint (read-only; cached, so a
    batch of many robots with the same wire pays the matrix exponential once)."""
    M = np.zeros((4, 4))
    M[0, 1] = 1.0
    M[0, 2] = c / J
    M[1, 0] = -K / J
    M[1, 1] = -(B + c) / J
    M[1, 2] = K / J - (B + c) * c / J ** 2
    # augmented input states [u0, du]: u(t) = u0 + du t/dt over the cycle (FOH);
    # with du = 0 this is the ZOH of the held input
    M[2, 3] = 1.0 / dt_s
    E = scipy.linalg.expm(M * dt_s)
    E.setflags(write=False)
    return E


class LoadVelocityEstimator:
    """Vectorised paper-eq.-(8) estimator over all joints (identity on rigid joints).

    ``omega_l_hat`` (n,) is a preallocated public array, updated in place and returned by
    :meth:`step`.
    """

    def __init__(self, params: MotorLegParams, dt_s: float = 1e-3, hold: str = "zoh"):
        if not dt_s > 0:
            raise ValueError("dt_s must be > 0")
        if hold not in ("zoh", "foh"):
            raise ValueError(f"hold must be 'zoh' (paper) or 'foh', got {hold!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.hold = hold
        n = self.n = params.n
        self.rigid = params.rigid.copy()
        # x+ = [a11 a12; a21 a22] x + [b1; b2] u + [d1; d2] (u - u_prev)
        # rigid rows: a = 0, b = [1, 0], d = 0  ->  omega_l_hat = omega_m exactly
        # coefficient rows a11 a12 a21 a22 b1 b2 as views of one array (one kernel argument)
        self._coef = np.zeros((6, n))
        a11, a12, a21, a22, b1, b2 = self._coef
        b1[:] = 1.0
        d1, d2 = np.zeros(n), np.zeros(n)
        self._shift = np.zeros(n)   # c_w / J_l
        for i in np.flatnonzero(~self.rigid):
            K, c = float(params.K_w[i]), float(params.c_w[i])
            J, B = float(params.J_l[i]), float(params.B_l[i])
            E = _discretised(K, c, J, B, self.dt_s)
            a11[i], a12[i] = E[0, :2]
            a21[i], a22[i] = E[1, :2]
            if hold == "zoh":
                b1[i], b2[i] = E[0, 2], E[1, 2]
            else:
                # x_k = Phi x_{k-1} + G0 u_{k-1} + G1 (u_k - u_{k-1})
                #     = Phi x + (G0 + ... ) written with u = u_k: G0 u_k + (G1 - G0)(u_k - u_{k-1})
                b1[i], b2[i] = E[0, 2], E[1, 2]
                d1[i], d2[i] = E[0, 3] - E[0, 2], E[1, 3] - E[1, 2]
            self._shift[i] = c / J
        self._a11, self._a12, self._a21, self._a22 = a11, a12, a21, a22
        self._b1, self._b2, self._d1, self._d2 = b1, b2, d1, d2
        # state rows x1 x2 t1 t2 omega_m_held omega_l_hat as views of one array (one kernel argument)
        self._state = np.zeros((6, n))
        self._x1, self._x2, self._t1, self._t2, self._omega_m_held, self.omega_l_hat = self._state
        self._du = np.zeros(n)
        self._omega_m_prev = np.zeros(n)

    def reset(self, omega_m, mask=None) -> np.ndarray:
        """Re-initialise ``omega_l = omega_m``, ``domega_l/dt = 0`` (stance start, paper Sec. 3.B).

        ``omega_m`` scalar or (n,); ``mask`` (bool (n,) or index array) limits the reset to
        some joints (e.g. the legs entering stance); ``None`` resets all.
        """
        w = np.broadcast_to(np.asarray(omega_m, float), (self.n,))
        idx: slice | np.ndarray
        if mask is None:
            idx = slice(None)
        else:
            idx = np.asarray(mask)
        self._x1[idx] = w[idx]
        self._x2[idx] = -self._shift[idx] * w[idx]
        self._omega_m_held[idx] = w[idx]
        self._omega_m_prev[idx] = w[idx]
        self.omega_l_hat[idx] = w[idx]
        return self.omega_l_hat

    def zoh_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(coef, state, shift)``: the (6, n) coefficient rows ``a11 a12 a21 a22 b1 b2`` of
        the exact discretisation, the (6, n) state rows ``x1 x2 t1 t2 omega_m_held omega_l_hat``
        that :meth:`step` (``hold="zoh"``) updates in place, and the (n,) ``c_w / J_l`` of the
        state shift (:meth:`reset`). For a compiled caller that fuses this step into a larger
        one (the leg controller's tick, :mod:`scitdog_cli.control.outer_tick`); the arrays are live."""
        return self._coef, self._state, self._shift

    def step(self, omega_m) -> np.ndarray:
        """Advance one cycle to the new motor velocity ``omega_m`` (n,); returns ``omega_l_hat``.

        ``hold="zoh"``: ``omega_m`` held over the cycle (paper). ``hold="foh"``: ``omega_m``
        ramps linearly from the previous sample to this one and the estimate is at this
        sample's time (no dt/2 timing error).
        """
        if self.hold == "zoh":
            w = omega_m
            if not (type(w) is np.ndarray and w.dtype == np.float64 and w.shape == self._x1.shape):
                w = np.ascontiguousarray(np.broadcast_to(np.asarray(w, dtype=float), self._x1.shape))
            estimator_zoh(w, self._coef, self._state)
            return self.omega_l_hat
        return self._step_foh(omega_m)

    def _step_foh(self, omega_m) -> np.ndarray:
        """``hold="foh"`` (not the paper's; no compiled twin): the held input plus the ramp terms."""
        x1 = self._x1
        x2 = self._x2
        t1 = self._t1
        t2 = self._t2
        u = self._omega_m_held
        du = self._du
        np.copyto(u, omega_m)
        # t1 = a11 x1 + a12 x2 + b1 u (+ d1 du)
        np.multiply(self._a11, x1, out=t1)
        np.multiply(self._a12, x2, out=t2)
        t1 += t2
        np.multiply(self._b1, u, out=t2)
        t1 += t2
        # x2 = a21 x1 + a22 x2 + b2 u (+ d2 du)
        x2 *= self._a22
        np.multiply(self._a21, x1, out=t2)
        x2 += t2
        np.multiply(self._b2, u, out=t2)
        x2 += t2
        np.subtract(u, self._omega_m_prev, out=du)
        np.multiply(self._d1, du, out=t2)
        t1 += t2
        np.multiply(self._d2, du, out=t2)
        x2 += t2
        np.copyto(self._omega_m_prev, u)
        np.copyto(x1, t1)
        np.copyto(self.omega_l_hat, x1)
        return self.omega_l_hat

    @property
    def domega_l_hat(self) -> np.ndarray:
        """Estimated load acceleration (allocates; 0 on rigid joints under the held input)."""
        return np.where(self.rigid, 0.0, self._x2 + self._shift * self._omega_m_held)


# ----------------------------------------------------------------------------- compiled kernels

@njit
def estimator_zoh(omega_m, coef, state):
    """Paper eq. (8), one cycle with ``omega_m`` held (:meth:`LoadVelocityEstimator.step`,
    ``hold="zoh"``), joint by joint: ``x1+ = a11 x1 + a12 x2 + b1 u``, ``x2+ = a22 x2 + a21 x1
    + b2 u``, ``omega_l_hat = x1+``. ``coef`` rows: a11 a12 a21 a22 b1 b2; ``state`` rows: x1 x2
    t1 t2 u (held omega_m) omega_l_hat (:meth:`LoadVelocityEstimator.zoh_arrays`)."""
    a11, a12, a21, a22, b1, b2 = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]
    x1, x2, t1, t2, u, out = state[0], state[1], state[2], state[3], state[4], state[5]
    for i in range(x1.shape[0]):
        ui = omega_m[i]
        u[i] = ui
        x1i = x1[i]
        t = a11[i] * x1i
        t = t + a12[i] * x2[i]
        t = t + b1[i] * ui
        w = x2[i] * a22[i]
        w = w + a21[i] * x1i
        t2[i] = b2[i] * ui
        w = w + t2[i]
        x2[i] = w
        t1[i] = t
        x1[i] = t
        out[i] = t


@njit
def estimator_reset(state, shift, j, w):
    """:meth:`LoadVelocityEstimator.reset` of joint ``j`` to the motor velocity ``w``
    (``omega_l = w``, ``domega_l/dt = 0``: ``x2 = -(c_w / J_l) w``; stance start, paper Sec. 3.B)."""
    state[0, j] = w
    state[1, j] = -shift[j] * w
    state[4, j] = w
    state[5, j] = w
