"""Gain schedules of the active compliance/impedance controller (paper Sec. 3.C).

Each schedule is a frozen dataclass with

* ``evaluate(x, out=None)``: the gain at ``x`` (any shape; vectorised). With ``out`` given the
  computation runs in place in ``out`` and allocates nothing (the 1 kHz hot path);
* ``bounds() -> (lo, hi)``: the range of the gain (the sector used by the stability analysis);
* ``kind``: the schedule's name in the controllers config (``type:`` key).

Stiffness schedules take the radial position error ``e_r = x_des^r - x^r`` (m), damping
schedules the radial rate error ``edot_r`` (m/s). Gains are Cartesian: N/m and N s/m, the
diagonal of ``K_vs,m`` and ``K_d,m`` in paper eq. (9).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..model.kernel_cache import njit

__all__ = ["ConstantGain", "SechStiffness", "ErfDamping", "ExponentialSpring", "wire_compensation",
           "make_schedule", "SCHEDULES", "gain", "gain_array", "wire_compensated", "wire_compensation_array",
           "SCHED_CONSTANT", "SCHED_SECH", "SCHED_ERF", "SCHED_EXP"]

#: the schedules' kinds in the compiled kernels (:func:`gain`; ``kernel_params`` of each class)
SCHED_CONSTANT, SCHED_SECH, SCHED_ERF, SCHED_EXP = 0, 1, 2, 3

_SECH_ARG_MAX = 700.0  # cosh(700) ~ 5e303 < float max: 1/cosh is 0 to double precision beyond


def _check(name: str, **vals) -> None:
    for k, v in vals.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}.{k}: expected a finite number >= 0, got {v!r}")


def _out_like(x, out):
    x = np.asarray(x, dtype=float)
    if out is None:
        return x, np.empty_like(x), True
    return x, out, False


def _ret(out, fresh):
    return out[()] if (fresh and out.ndim == 0) else out


def _evaluate(params, x, out):
    """:func:`gain_array` of the schedule ``params`` (its ``kernel_params``) at ``x``."""
    x, out, fresh = _out_like(x, out)
    xb = np.ascontiguousarray(np.broadcast_to(x, out.shape), dtype=float).reshape(-1)
    if out.flags.c_contiguous and out.dtype == np.float64:
        gain_array(*params, xb, out.reshape(-1))
    else:
        tmp = np.empty(xb.shape)
        gain_array(*params, xb, tmp)
        out[...] = tmp.reshape(out.shape)
    return _ret(out, fresh)


@dataclass(frozen=True)
class ConstantGain:
    """Linear spring or damper: ``K = k``."""

    k: float
    kind: ClassVar[str] = "constant"

    def __post_init__(self):
        _check("ConstantGain", k=self.k)

    def evaluate(self, x, out=None):
        return _evaluate(self.kernel_params, x, out)

    @property
    def kernel_params(self) -> tuple[int, float, float, float, float]:
        """``(kind, p0, p1, p2, p3)`` of :func:`gain`."""
        return (SCHED_CONSTANT, float(self.k), 0.0, 0.0, 0.0)

    def bounds(self):
        return (float(self.k), float(self.k))


@dataclass(frozen=True)
class SechStiffness:
    """Nonlinear stiffness, paper eq. (11).

    ``K_vs = k1 + 2 k2 / (exp(kc e) + exp(-kc e)) = k1 + k2 sech(kc e)``: ``k1 + k2`` at zero
    error (swing: stiff, accurate tracking), falling toward ``k1`` as the radial error grows
    after an impact (soft), rising again as the body recovers. Computed as ``1/cosh`` of the
    argument clipped to 700 (``cosh`` overflows past ~710; ``sech(700)`` is ~2e-304, already 0
    for the gain), so any finite or infinite error is safe.
    """

    k1: float
    k2: float
    kc: float
    kind: ClassVar[str] = "sech"

    def __post_init__(self):
        _check("SechStiffness", k1=self.k1, k2=self.k2, kc=self.kc)

    def evaluate(self, x, out=None):
        return _evaluate(self.kernel_params, x, out)

    @property
    def kernel_params(self) -> tuple[int, float, float, float, float]:
        """``(kind, p0, p1, p2, p3)`` of :func:`gain`."""
        return (SCHED_SECH, float(self.k1), float(self.k2), float(self.kc), 0.0)

    def bounds(self):
        return (float(self.k1), float(self.k1 + self.k2))


@dataclass(frozen=True)
class ErfDamping:
    """Nonlinear damping, paper eq. (12).

    ``K_d = k1 + k2 (1 + erf(-kc edot)) / 2``: ``k1 + k2/2`` at zero rate error (swing),
    low (toward ``k1``) while the leg is compressed (``edot_r = xdot_des^r - xdot^r > 0``:
    the foot moves toward the hip faster than planned), high (toward ``k1 + k2``) while it
    extends. ``erf`` saturates smoothly: no overflow for any input.
    """

    k1: float
    k2: float
    kc: float
    kind: ClassVar[str] = "erf"

    def __post_init__(self):
        _check("ErfDamping", k1=self.k1, k2=self.k2, kc=self.kc)

    def evaluate(self, x, out=None):
        return _evaluate(self.kernel_params, x, out)

    @property
    def kernel_params(self) -> tuple[int, float, float, float, float]:
        """``(kind, p0, p1, p2, p3)`` of :func:`gain`."""
        return (SCHED_ERF, float(self.k1), float(self.k2), float(self.kc), 0.0)

    def bounds(self):
        return (float(self.k1), float(self.k1 + self.k2))

    @property
    def midpoint(self) -> float:
        """``k1 + k2/2``: the gain at zero rate error (paper: ``K_d ~ K_d1 + K_d2/2`` in swing)."""
        return float(self.k1 + 0.5 * self.k2)


@dataclass(frozen=True)
class ExponentialSpring:
    """Exponential virtual spring of paper Fig. 6(b): ``K_vs = k (exp(|e| / e_unit_m) - 1)``.

    The paper writes ``125 (e^{|x_des^r - x^r|} - 1) N/m`` without the unit of the error.
    ``e_unit_m`` makes it explicit; configs/controllers.yaml uses 0.1 m (the error in
    decimetres, its comment gives the reasoning): the only reading under which Fig. 6's two
    springs, pressed by hand over the same stroke, are at the same scale (at 4 cm: 61 N/m and
    2.5 N against the linear spring's 75 N/m and 3 N; in metres 5 N/m, in centimetres 6.7 kN/m
    and 268 N). Zero stiffness at zero error. ``e_max_m`` (optional) caps ``|e|`` so
    the gain has a finite upper bound for the stability analysis; without it ``bounds()``
    returns ``hi = inf`` and the argument is clipped at 700 only to avoid overflow.
    """

    k: float
    e_unit_m: float
    e_max_m: float | None = None
    kind: ClassVar[str] = "exponential"

    def __post_init__(self):
        _check("ExponentialSpring", k=self.k)
        if not (math.isfinite(self.e_unit_m) and self.e_unit_m > 0):
            raise ValueError(f"ExponentialSpring.e_unit_m: expected a finite length > 0 m, got {self.e_unit_m!r}")
        if self.e_max_m is not None and not (math.isfinite(self.e_max_m) and self.e_max_m > 0):
            raise ValueError(f"ExponentialSpring.e_max_m: expected a length > 0 m or None, got {self.e_max_m!r}")

    @property
    def _arg_max(self) -> float:
        if self.e_max_m is None:
            return _SECH_ARG_MAX
        return min(self.e_max_m / self.e_unit_m, _SECH_ARG_MAX)

    def evaluate(self, x, out=None):
        return _evaluate(self.kernel_params, x, out)

    @property
    def kernel_params(self) -> tuple[int, float, float, float, float]:
        """``(kind, p0, p1, p2, p3)`` of :func:`gain`: ``p1 = 1 / e_unit``, ``p2`` the argument cap."""
        return (SCHED_EXP, float(self.k), 1.0 / self.e_unit_m, float(self._arg_max), 0.0)

    def bounds(self):
        hi = math.inf if self.e_max_m is None else float(self.k * math.expm1(self._arg_max))
        return (0.0, hi)


SCHEDULES = {cls.kind: cls for cls in (ConstantGain, SechStiffness, ErfDamping, ExponentialSpring)}


def wire_compensation(K_des, K_w_cart, out=None):
    """Wire compensation, paper eq. (10): ``K_vs = K_des K_w / (K_w - K_des)``.

    The virtual spring ``K_vs`` in series with the wire ``K_w`` (``1/K_des = 1/K_vs + 1/K_w``)
    gives the desired stiffness ``K_des``. ``K_w_cart`` is the wire stiffness in the same
    (Cartesian, N/m) units (see :func:`scitdog_cli.control.compliance.radial_wire_stiffness`).
    Raises ValueError if any ``K_des >= K_w_cart`` (no finite virtual spring can do it).
    With ``out`` the result is computed in place (``out`` may be ``K_des`` itself). The
    arithmetic is :func:`wire_compensated`'s.
    """
    K_des_a = np.asarray(K_des, dtype=float)
    K_w = np.asarray(K_w_cart, dtype=float)
    if np.any(K_des_a >= K_w):
        bad = np.broadcast_arrays(K_des_a, K_w)
        i = int(np.argmax((bad[0] >= bad[1]).ravel()))
        raise ValueError(f"wire_compensation: desired stiffness {bad[0].ravel()[i]:g} N/m is not below the "
                         f"wire's {bad[1].ravel()[i]:g} N/m (paper eq. (10) needs K_des < K_w)")
    kd, kw = np.broadcast_arrays(K_des_a, K_w)
    if out is None:
        res = np.empty(kd.shape)
        wire_compensation_array(np.ascontiguousarray(kd).reshape(-1), np.ascontiguousarray(kw).reshape(-1),
                                res.reshape(-1))
        return res[()] if res.ndim == 0 else res
    res = np.empty(kd.shape)
    wire_compensation_array(np.ascontiguousarray(kd).reshape(-1), np.ascontiguousarray(kw).reshape(-1),
                            res.reshape(-1))
    out[...] = res
    return out


def make_schedule(spec):
    """Build a schedule from a config entry, e.g. ``{"type": "sech", "k1": 500, "k2": 500, "kc": 30}``.

    ``spec`` may be a dict, a dataclass or an attribute namespace (the validated config's
    objects); an already-built schedule is returned as is. Unknown types or keys raise ValueError.
    """
    if isinstance(spec, tuple(SCHEDULES.values())):
        return spec
    if isinstance(spec, Mapping):
        d = dict(spec)
    elif dataclasses.is_dataclass(spec):
        d = dataclasses.asdict(spec)
    elif hasattr(spec, "__dict__"):
        d = dict(vars(spec))
    else:
        raise ValueError(f"make_schedule: expected a mapping with a 'type' key, got {spec!r}")
    kind = d.pop("type", None)
    if kind not in SCHEDULES:
        raise ValueError(f"make_schedule: unknown schedule type {kind!r}; expected one of {sorted(SCHEDULES)}")
    cls = SCHEDULES[kind]
    names = [f.name for f in dataclasses.fields(cls)]
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    extra = sorted(set(d) - set(names))
    missing = [n for n in required if n not in d]
    if extra or missing:
        raise ValueError(f"make_schedule: {kind!r} takes {names}" + (f"; unknown {extra}" if extra else "")
                         + (f"; missing {missing}" if missing else ""))
    try:
        return cls(**{k: (None if v is None else float(v)) for k, v in d.items()})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"make_schedule: {kind!r}: {exc}") from None


# ----------------------------------------------------------------------------- compiled kernels

@njit
def gain(kind, p0, p1, p2, p3, x):
    """One gain of a schedule at ``x`` (``kind``, ``p0..p3``: the class's ``kernel_params``):
    constant ``p0``; sech, paper eq. (11) (``p0 + p1 / cosh(min(|p2 x|, 700))``); erf, paper
    eq. (12) (``p0 + (1 + erf(-p2 x)) (0.5 p1)``); exponential, paper Fig. 6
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


@njit
def gain_array(kind, p0, p1, p2, p3, x, out):
    """:func:`gain` of every element of ``x`` (1-D) into ``out``."""
    for i in range(x.shape[0]):
        out[i] = gain(kind, p0, p1, p2, p3, x[i])


@njit
def wire_compensated(k_des, K_w):
    """Wire compensation, paper eq. (10), of one desired stiffness: ``K_vs = K_w (1 / (1 -
    k_des / K_w) - 1)`` (``= k_des K_w / (K_w - k_des)`` without dividing by ``k_des``)."""
    kv = k_des / K_w
    kv = 1.0 - kv
    kv = 1.0 / kv
    kv = kv - 1.0
    return kv * K_w


@njit
def wire_compensation_array(k_des, K_w, out):
    """:func:`wire_compensated` elementwise (1-D arrays)."""
    for i in range(k_des.shape[0]):
        out[i] = wire_compensated(k_des[i], K_w[i])
