"""Inner-loop torque (current) controller: the 5 kHz motor firmware, paper Sec. 3.A and Fig. 4.

Signal flow per joint and per firmware tick (period ``dt = 1 / rate_hz``)::

    i_des  = tau_ref / K_I                         desired current (paper: I_in)
    i_meas = i_out[k-1] + N(0, current_noise_A^2)  current sensor: last tick's current + noise
    e      = i_des - i_meas
    u      = kp e + ki * integral(e dt)            PI (no D: the sensor is noisy)
    y     += (1 - exp(-2 pi f_c dt)) (u - y)       first-order low-pass, exact ZOH discretisation
    i_out  = clip(y, +-tau_max / K_I)              saturation (paper Table 1: 33 Nm)
    tau_out = K_I i_out

Discretisation choices (documented because the tests' z-domain reference uses them): the
integral is a backward rectangle (``I[k] = I[k-1] + e[k] dt``, so ``u[k]`` already contains
``e[k]``), the filter is the exact ZOH of ``w_c / (s + w_c)`` with its input held over the
tick ending now (``y[k] = a y[k-1] + (1-a) u[k]``), and the measurement is the previous tick's
output, i.e. one sample of delay in the feedback path. The "actual current" is the
saturated filter output (electrical dynamics faster than the filter are neglected).

Anti-windup, two parts:

* conditional integration: while the output is saturated and the error would push it further
  into saturation (``sign(e) == sign(y)``), the PI integral is frozen;
* the saturation clamps the filter variable in place (``y = clip(y)``, as firmware that
  saturates its output variable does; physically the filter state is the current, which
  cannot exceed the limit). Without this the filter state winds up (to ~3.5x the limit for a
  60 Nm request) and, on release, the output stays pinned for ~5 ms while the integral
  unwinds, then undershoots: 10 Nm requested after 33 Nm gave a dip to 4 Nm.

``tau_filtered_Nm`` is ``K_I y`` *before* the clamp, so it shows how far the request exceeds
the limit.

Timing: ``tau_out`` of tick k is the filter value at the end of the tick, and the plant holds
it over the tick, i.e. the model is half a sample (0.1 ms) optimistic; against the continuous
closed loop the output leads by about one sample at low frequency (measured, see tests).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import _kernels

__all__ = ["InnerLoopParams", "InnerLoop", "closed_loop_tf", "torque_tracking_metrics"]


def _clip_minmax(x, lo, hi, out):
    np.minimum(x, hi, out=out)
    return np.maximum(out, lo, out=out)


# numpy's clip ufunc (maximum then minimum, NaN propagating: the same values as minimum then
# maximum for lo < hi) without np.clip's Python wrapper
_clip = getattr(getattr(np, "_core", None) and np._core.umath, "clip", None) or _clip_minmax


@dataclass(frozen=True)
class InnerLoopParams:
    """Firmware current-loop parameters (SI units; currents in A at the gearbox output).

    K_I_NmPerA      torque constant at the output (K_t x ratio) [Nm/A]
    kp              PI proportional gain [A/A]
    ki              PI integral gain [1/s]
    cutoff_hz       first-order low-pass cutoff after the PI (paper: 20 Hz)
    tau_max_Nm      torque saturation (paper Table 1: 33 Nm)
    current_noise_A std of the current-sensor Gaussian noise [A]
    rate_hz         firmware rate (paper: 5 kHz)
    """

    K_I_NmPerA: float
    kp: float
    ki: float
    cutoff_hz: float
    tau_max_Nm: float
    current_noise_A: float
    rate_hz: float

    def __post_init__(self):
        for f in ("K_I_NmPerA", "cutoff_hz", "tau_max_Nm", "rate_hz"):
            if not float(getattr(self, f)) > 0:
                raise ValueError(f"InnerLoopParams.{f} must be > 0")
        for f in ("kp", "ki", "current_noise_A"):
            if not float(getattr(self, f)) >= 0:
                raise ValueError(f"InnerLoopParams.{f} must be >= 0")
        for f in self.__dataclass_fields__:
            object.__setattr__(self, f, float(getattr(self, f)))

    @classmethod
    def from_robot(cls, robot) -> "InnerLoopParams":
        il = robot.inner_loop
        return cls(
            K_I_NmPerA=float(robot.motor.K_I_NmPerA),
            kp=float(il.kp),
            ki=float(il.ki),
            cutoff_hz=float(il.filter_cutoff_hz),
            tau_max_Nm=float(robot.motor.max_torque_Nm),
            current_noise_A=float(il.current_noise_A),
            rate_hz=float(il.rate_hz),
        )

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def i_max_A(self) -> float:
        return self.tau_max_Nm / self.K_I_NmPerA

    @property
    def filter_alpha(self) -> float:
        """Exact ZOH coefficient ``1 - exp(-2 pi f_c dt)`` of the low-pass filter."""
        return 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt_s)


class InnerLoop:
    """Vectorised model of ``n`` motor boards' current loops (see module docstring).

    Public arrays (shape ``(n,)``), updated in place by :meth:`step`:
    ``i_des_A, i_meas_A, i_out_A, tau_filtered_Nm, tau_out_Nm, saturated`` (bool), and the
    PI integral ``integral_As``.
    """

    def __init__(self, params: InnerLoopParams, n: int = 12,
                 rng: np.random.Generator | None = None):
        self.params = params
        self.n = int(n)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.dt_s = params.dt_s
        self._a = params.filter_alpha
        self._inv_KI = 1.0 / params.K_I_NmPerA
        n = self.n
        self.i_des_A = np.zeros(n)
        self.i_meas_A = np.zeros(n)
        self.i_out_A = np.zeros(n)
        self.tau_filtered_Nm = np.zeros(n)
        self.tau_out_Nm = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        self.integral_As = np.zeros(n)
        self._y = np.zeros(n)        # filter state [A]
        self._e = np.zeros(n)
        self._u = np.zeros(n)
        self._noise = np.zeros(n)
        self._tmp = np.zeros(n)
        self._push = np.zeros(n, dtype=bool)
        self._push2 = np.zeros(n, dtype=bool)
        self._push_f = np.zeros(n)
        # scalars as 0-d arrays: a Python float ufunc operand allocates a scalar per call
        self._c_dt = np.array(self.dt_s)
        self._c_kp = np.array(params.kp)
        self._c_ki = np.array(params.ki)
        self._c_a = np.array(self._a)
        self._c_invKI = np.array(self._inv_KI)
        self._c_KI = np.array(params.K_I_NmPerA)
        self._c_imax = np.array(params.i_max_A)
        self._c_nimax = np.array(-params.i_max_A)
        self._sigma = params.current_noise_A
        self._c_sigma = np.array(params.current_noise_A)
        self._c_zero = np.array(0.0)

    def reset(self) -> None:
        """Zero every state (integral, filter, last current)."""
        for a in (self.i_des_A, self.i_meas_A, self.i_out_A, self.tau_filtered_Nm,
                  self.tau_out_Nm, self.integral_As, self._y, self._e, self._u):
            a[:] = 0.0
        self.saturated[:] = False

    def step(self, tau_ref_Nm) -> np.ndarray:
        """One firmware tick: torque reference (n,) -> output torque ``tau_out_Nm`` (n,)."""
        e = self._e
        u = self._u
        tmp = self._tmp
        y = self._y
        np.multiply(tau_ref_Nm, self._c_invKI, out=self.i_des_A)
        # measured current: the current flowing since the last tick, plus sensor noise
        if self._sigma > 0.0:
            self.rng.standard_normal(out=self._noise)
            self._noise *= self._c_sigma
            np.add(self.i_out_A, self._noise, out=self.i_meas_A)
        else:
            np.copyto(self.i_meas_A, self.i_out_A)
        np.subtract(self.i_des_A, self.i_meas_A, out=e)
        # conditional integration: freeze while saturated and e pushes further out
        np.greater(e, self._c_zero, out=self._push)
        np.greater(y, self._c_zero, out=self._push2)
        np.equal(self._push, self._push2, out=self._push)     # sign(e) == sign(y) (approx.)
        np.logical_and(self._push, self.saturated, out=self._push)
        np.logical_not(self._push, out=self._push)              # integrate where allowed
        np.copyto(self._push_f, self._push)    # float mask: float*bool needs a cast buffer
        np.multiply(e, self._c_dt, out=tmp)
        tmp *= self._push_f
        self.integral_As += tmp
        # PI
        np.multiply(e, self._c_kp, out=u)
        np.multiply(self.integral_As, self._c_ki, out=tmp)
        u += tmp
        # first-order low-pass, exact ZOH: y += a (u - y)
        np.subtract(u, y, out=tmp)
        tmp *= self._c_a
        y += tmp
        np.multiply(y, self._c_KI, out=self.tau_filtered_Nm)
        # saturation
        np.minimum(y, self._c_imax, out=self.i_out_A)      # np.clip's wrapper allocates
        np.maximum(self.i_out_A, self._c_nimax, out=self.i_out_A)
        np.not_equal(self.i_out_A, y, out=self.saturated)
        np.copyto(y, self.i_out_A)                          # the filter state is clamped too
        np.multiply(self.i_out_A, self._c_KI, out=self.tau_out_Nm)
        return self.tau_out_Nm

    # ------------------------------------------------------------------ block of ticks
    def bind_block(self, i_des, i_meas, i_out, tau_filtered, tau_out) -> None:
        """Bind (n, self.n) output arrays (e.g. column views of a log buffer) for :meth:`step_block`.

        Row ``k`` of each receives the tick-``k`` value of the public array of the same name.
        """
        blocks = (i_des, i_meas, i_out, tau_filtered, tau_out)
        nb = i_des.shape[0]
        for b in blocks:
            if b.shape != (nb, self.n):
                raise ValueError(f"bind_block: expected arrays of shape ({nb}, {self.n}), got {b.shape}")
        self._blk = blocks
        self._blk_n = nb
        self._blk_rows = tuple(tuple(b[k] for b in (i_meas, i_out)) for k in range(nb))
        self._blk_yp = np.zeros((nb, self.n))          # filter output before the clamp, per tick
        self._blk_yp_rows = tuple(self._blk_yp[k] for k in range(nb))
        self._blk_noise = np.zeros((nb, self.n))
        self._blk_noise_rows = tuple(self._blk_noise[k] for k in range(nb))
        self._zero_sat = bytes(self.n)
        p = self.params
        self._blk_scalars = (self._sigma, self._inv_KI, p.K_I_NmPerA, self.dt_s, p.kp, p.ki, self._a,
                             p.i_max_A, -p.i_max_A)

    def step_block(self, tau_ref_Nm) -> np.ndarray:
        """``n`` firmware ticks at a constant torque reference into the bound arrays (see
        :meth:`bind_block`); returns the ``tau_out`` block.

        Bit-for-bit the same as ``n`` calls of :meth:`step` (same operations on the same values,
        the sensor noise drawn in one call from the same stream), with a fraction of the numpy
        calls: the model has no plant feedback (the current is the filter output), so a whole
        outer period of firmware ticks can run before the physics steps that use them.
        """
        if self.use_kernel:
            return self._step_block_kernel(tau_ref_Nm)
        return self._step_block_numpy(tau_ref_Nm)

    #: run :meth:`step_block` through :func:`scitdog_cli._kernels.inner_loop_block` (numba) when
    #: available; the numpy code below is the reference and the fallback (same results)
    use_kernel = _kernels.AVAILABLE

    def _step_block_kernel(self, tau_ref_Nm) -> np.ndarray:
        i_des_b, i_meas_b, i_out_b, tau_f_b, tau_out_b = self._blk
        noisy = self._sigma > 0.0
        if noisy:
            self.rng.standard_normal(out=self._blk_noise)
        _kernels.inner_loop_block(
            np.asarray(tau_ref_Nm, dtype=float), self._blk_noise, noisy,
            *self._blk_scalars, self._y, self.integral_As, self.saturated,
            self.i_des_A, self._blk_yp, i_des_b, i_meas_b, i_out_b, tau_f_b, tau_out_b,
            self.i_meas_A, self.i_out_A, self.tau_filtered_Nm, self.tau_out_Nm)
        return tau_out_b

    def _step_block_numpy(self, tau_ref_Nm) -> np.ndarray:
        i_des_b, i_meas_b, i_out_b, tau_f_b, tau_out_b = self._blk
        e, u, tmp = self._e, self._u, self._tmp
        integ = self.integral_As
        add, sub, mul, clip = np.add, np.subtract, np.multiply, _clip
        c_dt, c_kp, c_ki, c_a = self._c_dt, self._c_kp, self._c_ki, self._c_a
        d = self.i_des_A
        mul(tau_ref_Nm, self._c_invKI, out=d)
        noisy = self._sigma > 0.0
        if noisy:
            self.rng.standard_normal(out=self._blk_noise)
            self._blk_noise *= self._c_sigma
        sat = self.saturated
        zero_sat = self._zero_sat
        y = self._y                       # the clamped filter state of the previous tick
        noise_rows, yp_rows = self._blk_noise_rows, self._blk_yp_rows
        for k in range(self._blk_n):
            im, io = self._blk_rows[k]
            yp = yp_rows[k]
            if noisy:
                add(y, noise_rows[k], out=im)     # i_meas = i_out (= y) of the previous tick + noise
            else:
                np.copyto(im, y)
            sub(d, im, out=e)
            mul(e, c_dt, out=tmp)
            if sat.tobytes() != zero_sat:          # conditional integration (see step())
                push, push2 = self._push, self._push2
                np.greater(e, self._c_zero, out=push)
                np.greater(y, self._c_zero, out=push2)
                np.equal(push, push2, out=push)
                np.logical_and(push, sat, out=push)
                np.logical_not(push, out=push)
                np.copyto(self._push_f, push)
                tmp *= self._push_f
            add(integ, tmp, out=integ)
            mul(e, c_kp, out=u)
            mul(integ, c_ki, out=tmp)
            add(u, tmp, out=u)
            sub(u, y, out=tmp)
            mul(tmp, c_a, out=tmp)
            add(y, tmp, out=yp)
            clip(yp, self._c_nimax, self._c_imax, out=io)
            np.not_equal(io, yp, out=sat)
            y = io
        n1 = self._blk_n - 1
        np.copyto(self._y, y)
        i_des_b[:] = d
        mul(self._blk_yp, self._c_KI, out=tau_f_b)
        mul(i_out_b, self._c_KI, out=tau_out_b)
        np.copyto(self.i_meas_A, i_meas_b[n1])
        np.copyto(self.i_out_A, i_out_b[n1])
        np.copyto(self.tau_filtered_Nm, tau_f_b[n1])
        np.copyto(self.tau_out_Nm, tau_out_b[n1])
        return tau_out_b


def closed_loop_tf(params: InnerLoopParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``I_out/I_des = C G / (1 + C G)``, ``C = kp + ki/s``, ``G = w_c/(s + w_c)``.

    No noise, no saturation, no sampling. Coefficients highest power first::

        num = [w_c kp, w_c ki],  den = [1, w_c (1 + kp), w_c ki]

    With ``ki = kp w_c`` the PI zero cancels the filter pole and the loop is first order with
    bandwidth ``kp f_c`` (configs/robot.yaml: 60 Hz). Not simplified here.
    """
    wc = 2.0 * math.pi * params.cutoff_hz
    num = np.array([wc * params.kp, wc * params.ki])
    den = np.array([1.0, wc * (1.0 + params.kp), wc * params.ki])
    return num, den


def torque_tracking_metrics(t, tau_ref, tau_out, freq_hz: float) -> dict:
    """Tracking metrics of a sinusoidal torque experiment (the pi_torque experiment).

    ``t`` (N,) [s]; ``tau_ref``, ``tau_out`` (N,) or (N, k) [Nm]. Each signal is fitted by
    least squares with ``a sin(w t) + b cos(w t) + c`` at ``w = 2 pi freq_hz``.
    Returns (floats, or arrays of shape (k,) for 2-D input):

    ``rms_error_Nm``, ``max_abs_error_Nm`` of ``tau_out - tau_ref``; ``gain`` (fitted
    amplitude ratio out/ref); ``phase_deg`` (phase of out relative to ref, in (-180, 180],
    negative = lag); ``ref_amplitude_Nm``, ``out_amplitude_Nm``; ``residual_rms_Nm`` (rms of
    what the sine fit of ``tau_out`` leaves: noise and ripple).
    """
    t = np.asarray(t, float)
    r = np.asarray(tau_ref, float)
    o = np.asarray(tau_out, float)
    if r.shape != o.shape or r.shape[0] != t.shape[0]:
        raise ValueError("t, tau_ref, tau_out must have matching first dimensions")
    w = 2.0 * math.pi * float(freq_hz)
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    cr, *_ = np.linalg.lstsq(A, r, rcond=None)
    co, *_ = np.linalg.lstsq(A, o, rcond=None)
    zr = cr[0] + 1j * cr[1]       # a sin + b cos = Im((a + j b) e^{jwt})
    zo = co[0] + 1j * co[1]
    err = o - r
    resid = o - A @ co

    def _f(x):
        x = np.asarray(x)
        return float(x) if x.ndim == 0 else x

    return {
        "rms_error_Nm": _f(np.sqrt(np.mean(err ** 2, axis=0))),
        "max_abs_error_Nm": _f(np.max(np.abs(err), axis=0)),
        "gain": _f(np.abs(zo) / np.abs(zr)),
        "phase_deg": _f(np.degrees(np.angle(zo / zr))),
        "ref_amplitude_Nm": _f(np.abs(zr)),
        "out_amplitude_Nm": _f(np.abs(zo)),
        "residual_rms_Nm": _f(np.sqrt(np.mean(resid ** 2, axis=0))),
    }
