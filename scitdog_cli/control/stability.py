"""Stability of one joint under the compliance controller: paper eqs. (13)-(17) and beyond.

The paper (Section 3.D) treats one joint as the motor-wire-load plant of eq. (2) under the
PD law of eq. (9) mapped to joint space, with a constant damping ``K_d`` and a nonlinear,
time-varying stiffness ``K_vs`` in the sector ``(0, K_vs,max)``. It closes ``K_d`` around the
plant, which gives the linear part of a Lur'e system (eq. (13))::

    P(s) = theta_l(s)/u(s) = K_w / (a s^4 + b s^3 + c s^2 + d s)        (13)
    a = J_l J_m,  b = J_m B_l + J_l B_m,  c = (J_m + J_l) K_w + B_l B_m,
    d = K_w (B_m + B_l + K_d)                                            (14)

and reads the stability limit off the real-axis crossing of the Popov plot, eqs. (15)-(17).

What this module adds to the paper, and why:

* **Which feedback.** Eq. (13) uses the *load* angle and velocity as outputs ("by changing
  the output": eq. (2) is load velocity over motor torque). The robot's encoders sit on the
  motor side of the wire (paper Sec. 2: the encoders measure the gearbox output), so the loop it actually runs is *collocated*:
  ``tau_out = -K_vs theta_m - K_d omega_m``. Motor torque to motor velocity of a mass-spring-
  mass chain with non-negative damping is positive real, and a PD with positive gains is
  passive, so the collocated continuous loop is stable for every positive gain (sampling and
  delay break that passivity: see the discrete-time checks). The load-side
  loop of the paper is not: with little physical damping, a load-side ``K_d`` through a
  compliant wire destabilises the wire mode and eq. (17) turns negative. Both are built here
  from the same ODEs (:func:`closed_loop_matrix`) and compared.
* **A real Popov check.** Eq. (16) evaluates the Popov plot only where it crosses the real
  axis (``omega_0 = sqrt(d/b)``). Every Popov line passes through ``-1/K_vs,max`` and the
  plot point there lies on the real axis whatever the slope, so that crossing bounds every
  Popov line: it is exactly the Nyquist/Routh-Hurwitz limit of a *constant* gain
  (``a s^4 + b s^3 + c s^2 + d s + K_w K_vs`` Hurwitz), not a certificate for a nonlinear,
  time-varying one. :func:`kvs_max_popov` searches over line slopes ``1/q``, ``q >= 0``,
  and returns the largest *certified* sector, which can only be smaller
  (:func:`kvs_max_hurwitz`); for a lightly damped wire mode it is far smaller (the
  integrator wants a large ``q``, the resonance a small one).
* **The pole at s = 0.** ``P(s)`` has an integrator: this is the *critical case* of the
  Popov criterion (the plant is not Hurwitz). The criterion then needs, besides the frequency
  inequality, that the loop closed with a small gain ``eps > 0`` be asymptotically stable,
  i.e. that ``P/(1 + eps P)`` be Hurwitz for small ``eps``; with a simple pole at 0 and residue
  ``K_w/d > 0`` this holds iff the cubic ``a s^3 + b s^2 + c s + d`` is Hurwitz
  (``b c > a d``), and the sector is open at 0: ``(0, K_vs,max)``. The frequency function is
  finite at ``omega -> 0`` (``Re P -> -K_w c/d^2``, ``omega Im P -> -K_w/d``), so the
  low-frequency end is evaluated in closed form (eq. (15) with ``omega^2`` cancelled).
* **The discrete-time limit.** The outer loop runs at 1 kHz with one sample of computational
  delay: :func:`discrete_stability` discretises the plant with a zero-order hold, closes the
  sampled PD loop and returns the spectral radius. the rule of thumb is
  ``K_d < 2 J/T`` (``J = J_m`` on the motor side of a compliant joint, ``J_m + J_l`` on a rigid
  one); with one sample of delay a pure inertia is limited to ``J/T``.
* **Rigid joints.** The hips have no wire (``K_w = inf``). Dividing eq. (14) by ``K_w`` and
  letting ``K_w -> inf`` leaves ``P(s) = 1/((J_m + J_l) s^2 + (B_m + B_l + K_d) s)``: the
  functions below use that limit (numerator 1, coefficients ``(0, 0, J_m + J_l,
  B_m + B_l + K_d)``), and ``K_vs,max = inf`` for any ``K_d > -(B_m + B_l)``.
* **Cartesian gains.** The paper's gains are Cartesian (N/m, N s/m) while (17) is joint space:
  with isotropic Cartesian gains ``k I_3`` the joint-space diagonal is ``k (J^T J)_jj``, see
  :func:`joint_gains_from_cartesian` and :func:`nominal_jacobian_column_norms_sq`.

Everything here is SISO per joint (the off-diagonal terms of ``J^T K J`` are dropped) and
ignores the 5 kHz inner current loop (the paper says to stay conservative for it). SI units:
Nm/rad, Nm s/rad, kg m^2, rad/s, s.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal

__all__ = [
    "JointPlant",
    "popov_coefficients",
    "popov_plant_tf",
    "popov_plot",
    "kvs_max_closed_form",
    "kd_limit_eq17",
    "kvs_max_popov",
    "kvs_max_hurwitz",
    "plant_state_space",
    "closed_loop_matrix",
    "max_real_eig",
    "kvs_max_eig",
    "discrete_stability",
    "kd_max_discrete",
    "kd_rule_of_thumb",
    "joint_gains_from_cartesian",
    "nominal_jacobian_column_norms_sq",
    "StabilityReport",
    "analyse",
    "analyse_joint",
]

_JOINTS = ("span", "swing", "knee")
_FEEDBACKS = ("load", "motor")


# ============================================================================ the plant
@dataclass(frozen=True)
class JointPlant:
    """One joint's motor-wire-load plant, joint space at the gearbox output (SI units).

    J_m  motor inertia reflected to the output (rotor inertia x ratio^2) [kg m^2]
    B_m  motor + gearbox viscous friction [Nm s/rad]
    J_l  load inertia about the joint axis [kg m^2]
    B_l  joint-bearing viscous friction [Nm s/rad]
    K_w  wire stiffness [Nm/rad]; ``math.inf`` for a rigid joint (motor and load one body)
    c_w  wire damping [Nm s/rad]. Not in the paper (its eqs. (2) and (13)-(17) assume an
         undamped wire, ``c_w = 0``, the default); used by the state-space and discrete-time
         checks only. The paper-equation functions refuse a plant with ``c_w != 0``.
    """

    J_m: float
    B_m: float
    J_l: float
    B_l: float
    K_w: float
    c_w: float = 0.0

    def __post_init__(self):
        for name in ("J_m", "B_m", "J_l", "B_l", "K_w", "c_w"):
            v = float(getattr(self, name))
            if math.isnan(v):
                raise ValueError(f"JointPlant.{name} is NaN")
            object.__setattr__(self, name, v)
        if not (self.J_m > 0 and self.J_l > 0 and math.isfinite(self.J_m) and math.isfinite(self.J_l)):
            raise ValueError(f"JointPlant: inertias must be finite and > 0 (J_m={self.J_m}, J_l={self.J_l})")
        if self.B_m < 0 or self.B_l < 0 or self.c_w < 0:
            raise ValueError("JointPlant: damping terms B_m, B_l, c_w must be >= 0")
        if not self.K_w > 0:
            raise ValueError(f"JointPlant.K_w must be > 0 (inf for a rigid joint), got {self.K_w}")
        if self.rigid and self.c_w != 0.0:
            raise ValueError("JointPlant: a rigid joint (K_w = inf) has no wire damping")

    @property
    def rigid(self) -> bool:
        """True for a rigid joint (``K_w = inf``): motor and load are one inertia."""
        return math.isinf(self.K_w)

    @property
    def wire_mode_radps(self) -> float:
        """Undamped wire mode ``sqrt(K_w (1/J_m + 1/J_l))`` [rad/s]; inf on a rigid joint."""
        return math.sqrt(self.K_w * (1.0 / self.J_m + 1.0 / self.J_l)) if not self.rigid else math.inf

    def params(self) -> dict:
        """The paper's five parameters as plain floats (``K_w = inf`` stays ``inf``)."""
        return {"J_m": self.J_m, "B_m": self.B_m, "J_l": self.J_l, "B_l": self.B_l, "K_w": self.K_w}

    @classmethod
    def from_robot(cls, robot, joint: str | int = "knee", wire_damping: bool = False) -> JointPlant:
        """Build the plant of one joint type from the robot config (configs/robot.yaml).

        ``joint`` is ``'span'``, ``'swing'``, ``'knee'`` or 0..2. ``J_m = rotor_inertia_kgm2 *
        gear_ratio**2``; ``B_m``, ``J_l``, ``B_l`` are the per-joint-type entries of
        ``robot.motor``; ``K_w = robot.wire.K_w`` on the knee and ``inf`` on the rigid hips.
        ``wire_damping=True`` adds the wire damper of the simulation model,
        ``c_w = 2 zeta sqrt(K_w J_m J_l / (J_m + J_l))`` with ``zeta = robot.wire.damping_ratio``
        (as in ``model/motor_leg.py``); the default is the paper's undamped wire.
        """
        j = _joint_index(joint)
        m = robot.motor
        J_m = float(m.rotor_inertia_kgm2) * float(m.gear_ratio) ** 2
        J_l = float(m.J_l[j])
        K_w = float(robot.wire.K_w) if j == 2 else math.inf
        c_w = 0.0
        if wire_damping and j == 2:
            c_w = 2.0 * float(robot.wire.damping_ratio) * math.sqrt(K_w * J_m * J_l / (J_m + J_l))
        return cls(J_m=J_m, B_m=float(m.B_m[j]), J_l=J_l, B_l=float(m.B_l[j]), K_w=K_w, c_w=c_w)


def _joint_index(joint) -> int:
    if isinstance(joint, str):
        if joint not in _JOINTS:
            raise ValueError(f"joint must be one of {_JOINTS}, got {joint!r}")
        return _JOINTS.index(joint)
    j = int(joint)
    if j not in (0, 1, 2):
        raise ValueError(f"joint index must be 0 (span), 1 (swing) or 2 (knee), got {joint!r}")
    return j


def _check_feedback(feedback: str) -> str:
    if feedback not in _FEEDBACKS:
        raise ValueError(f"feedback must be 'load' or 'motor', got {feedback!r}")
    return feedback


def _require_paper_plant(plant: JointPlant) -> None:
    if plant.c_w != 0.0:
        raise ValueError(
            "paper eqs. (13)-(17) model an undamped wire (c_w = 0); use "
            "dataclasses.replace(plant, c_w=0.0) or the eigenvalue functions for a damped wire"
        )


# ============================================================================ eqs. (13)-(17)
def _popov_gain_and_coefficients(plant: JointPlant, K_d):
    """Numerator gain and denominator coefficients of eq. (13); rigid limit when K_w = inf."""
    _require_paper_plant(plant)
    K_d = np.asarray(K_d, dtype=float)
    if plant.rigid:
        z = np.zeros_like(K_d)
        return 1.0, z, z, z + (plant.J_m + plant.J_l), plant.B_m + plant.B_l + K_d
    a, b, c, d = popov_coefficients(plant, K_d)
    return plant.K_w, a, b, c, d


def popov_coefficients(plant: JointPlant, K_d):
    """Denominator coefficients ``(a, b, c, d)`` of ``P(s)``, paper eq. (14).

    ``a = J_l J_m``, ``b = J_m B_l + J_l B_m``, ``c = J_m K_w + J_l K_w + B_l B_m``,
    ``d = K_w B_m + K_w B_l + K_d K_w``. ``K_d`` [Nm s/rad] may be an array (then ``d`` is).

    For a rigid joint (``K_w = inf``) eq. (14) diverges; this returns its limit divided by
    ``K_w``, ``(0, 0, J_m + J_l, B_m + B_l + K_d)``, for which the numerator of eq. (13) is 1
    (see :func:`popov_plant_tf`).
    """
    _require_paper_plant(plant)
    if plant.rigid:
        _, a, b, c, d = _popov_gain_and_coefficients(plant, K_d)
        return _scalar_or_array(a), _scalar_or_array(b), _scalar_or_array(c), _scalar_or_array(d)
    J_m, B_m, J_l, B_l, K_w = plant.J_m, plant.B_m, plant.J_l, plant.B_l, plant.K_w
    K_d = np.asarray(K_d, dtype=float)
    a = J_l * J_m
    b = J_m * B_l + J_l * B_m
    c = J_m * K_w + J_l * K_w + B_l * B_m
    d = K_w * B_m + K_w * B_l + K_d * K_w
    return float(a), float(b), float(c), _scalar_or_array(d)


def popov_plant_tf(plant: JointPlant, K_d: float):
    """``(num, den)`` of ``P(s) = K_w / (a s^4 + b s^3 + c s^2 + d s)``, paper eq. (13).

    ``P`` is the load angle over the stiffness input ``u`` once ``tau_out = u - K_d omega_l``
    is closed around eq. (2); the loop is then ``u = -K_vs theta_l``. Polynomials in
    descending powers of ``s`` (``scipy.signal`` convention). Rigid joint: ``num = [1]``,
    ``den = [0, 0, J_m + J_l, B_m + B_l + K_d, 0]``.
    """
    g, a, b, c, d = _popov_gain_and_coefficients(plant, float(K_d))
    return np.array([g]), np.array([float(a), float(b), float(c), float(d), 0.0])


def popov_plot(plant: JointPlant, K_d: float, omega):
    """Popov plot ``(Re P(j omega), omega Im P(j omega))``, paper eq. (15).

    Eq. (15): ``Re P = K_w (a w^4 - c w^2) / D``, ``w Im P = -K_w w^2 (d - b w^2) / D`` with
    ``D = (a w^4 - c w^2)^2 + w^2 (d - b w^2)^2``. Numerator and ``D`` share a factor ``w^2``,
    cancelled here so that ``omega = 0`` gives the finite low-frequency limit of the critical
    case (``Re P -> -K_w c/d^2``, ``w Im P -> -K_w/d``). ``omega`` [rad/s] may be an array.
    """
    g, a, b, c, d = _popov_gain_and_coefficients(plant, float(K_d))
    w = np.asarray(omega, dtype=float)
    w2 = w * w
    x = a * w2 - c            # (a w^4 - c w^2) / w^2
    y = d - b * w2
    den = w2 * x * x + y * y  # D / w^2
    re = g * x / den
    w_im = -g * y / den
    return _scalar_or_array(re), _scalar_or_array(w_im)


def kvs_max_closed_form(plant: JointPlant, K_d):
    """Largest stiffness of the paper's criterion, paper eqs. (16)-(17) [Nm/rad].

    Eq. (16): the Popov plot crosses the real axis at ``omega_0 = sqrt(d/b)`` where
    ``Re P(j omega_0) = K_w / (a d^2/b^2 - c d/b)`` and ``K_vs,max = -1/Re P(j omega_0)``;
    eq. (17) spells it out with ``D = B_m + B_l + K_d``::

        K_vs,max = (J_m K_w + J_l K_w + B_l B_m) D / (J_m B_l + J_l B_m)
                   - J_m J_l K_w D^2 / (J_m B_l + J_l B_m)^2

    Vectorised over ``K_d``. The result **can be negative**: then ``b c < a d``, the cubic
    ``a s^3 + b s^2 + c s + d`` is not Hurwitz, and *no* positive stiffness stabilises the
    load-side loop at that ``K_d`` (large load-side damping through a compliant, lightly damped
    wire destabilises the wire mode). Rigid joint: ``inf`` where ``D > 0``, ``-inf`` otherwise.
    This is the same number as the Routh-Hurwitz limit for a constant ``K_vs``
    (:func:`kvs_max_hurwitz`), not a certified Popov sector (:func:`kvs_max_popov`).
    """
    _require_paper_plant(plant)
    K_d = np.asarray(K_d, dtype=float)
    D = plant.B_m + plant.B_l + K_d
    if plant.rigid:
        return _scalar_or_array(np.where(D > 0, np.inf, -np.inf))
    J_m, B_m, J_l, B_l, K_w = plant.J_m, plant.B_m, plant.J_l, plant.B_l, plant.K_w
    b = J_m * B_l + J_l * B_m
    if b <= 0:
        raise ValueError("eq. (17) needs J_m B_l + J_l B_m > 0 (some physical damping)")
    kvs = (J_m * K_w + J_l * K_w + B_l * B_m) * D / b - J_m * J_l * K_w * D**2 / b**2
    return _scalar_or_array(kvs)


def kd_limit_eq17(plant: JointPlant) -> float:
    """Largest ``K_d`` [Nm s/rad] for which eq. (17) is positive (load-side feedback).

    Eq. (17) is ``D (c/b - a K_w D / b^2)`` with ``D = B_m + B_l + K_d``: it changes sign at
    ``D = b c / (a K_w)``, i.e. ``K_d = b c / (a K_w) - B_m - B_l`` (the cubic
    ``a s^3 + b s^2 + c s + d`` stops being Hurwitz there). Can be negative: then no
    ``K_d >= 0`` admits a stabilising load-side stiffness. ``inf`` for a rigid joint.
    """
    _require_paper_plant(plant)
    if plant.rigid:
        return math.inf
    _, a, b, c, _ = _popov_gain_and_coefficients(plant, 0.0)
    return float(b * c / (a * plant.K_w) - plant.B_m - plant.B_l)


# ============================================================================ numerical Popov check
def _popov_frequency_grid(a, b, c, d, n: int = 4000) -> np.ndarray:
    """Dense log grid spanning every characteristic frequency of ``P``, plus ``sqrt(d/b)``."""
    chars = [d / c]
    if b > 0:
        chars.append(math.sqrt(d / b))
    if a > 0:
        chars.append(math.sqrt(c / a))
        chars.append(b / a)
    chars = [w for w in chars if np.isfinite(w) and w > 0]
    lo, hi = min(chars) * 1e-4, max(chars) * 1e4
    grid = np.geomspace(lo, hi, n)
    return np.sort(np.concatenate([grid, np.array(chars)]))


def _popov_margin(plant, K_d, q, grid) -> float:
    """``m(q) = sup_{omega >= 0} -(Re P - q omega Im P)``, floored at the ``omega -> inf`` limit 0."""

    def f(w):
        re, w_im = popov_plot(plant, K_d, w)
        return re - q * w_im

    vals = f(grid)
    best = float(vals.min())
    # Refine every grid-local minimum among the lowest few: at the optimal slope the worst
    # frequencies are typically two or more nearly equal dips (minimax), not one.
    inner = np.flatnonzero((vals[1:-1] <= vals[:-2]) & (vals[1:-1] <= vals[2:])) + 1
    cand = np.concatenate([inner, [int(np.argmin(vals))]])
    cand = np.unique(cand[np.argsort(vals[cand])][:6])
    for i in cand:
        lo = grid[max(i - 1, 0)]
        hi = grid[min(i + 1, len(grid) - 1)]
        if hi > lo:
            res = scipy.optimize.minimize_scalar(
                lambda lw: float(f(math.exp(lw))), bounds=(math.log(lo), math.log(hi)),
                method="bounded", options={"xatol": 1e-10},
            )
            best = min(best, float(res.fun))
    best = min(best, float(f(0.0)))  # the critical case's finite omega -> 0 limit
    return max(-best, 0.0)


def kvs_max_popov(plant: JointPlant, K_d: float, return_q: bool = False):
    """Largest Popov-certified stiffness sector ``(0, k)`` at constant ``K_d`` [Nm/rad].

    A true numerical Popov test on the ``P(s)`` of paper eq. (13): the largest ``k`` for which
    some line slope ``q >= 0`` gives ``Re[(1 + j omega q) P(j omega)] + 1/k > 0`` for all
    ``omega > 0``. With ``f_q(omega) = Re P - q omega Im P`` (eq. (15)) that is
    ``k = 1 / min_q max_omega (-f_q)``: ``max_omega`` on a dense log grid (4000 points over
    every characteristic frequency of ``P`` +- 4 decades, plus ``omega_0`` and the
    ``omega -> 0`` limit) with a bounded refinement of the deepest local dips; ``min_q``
    (a convex function of ``q``) on a log grid, then a bounded Brent search in the bracket.
    ``inf`` when ``f_q >= 0`` everywhere for some ``q``.

    Critical case (pole of ``P`` at ``s = 0``): the sector must be open at 0 and the loop
    closed with a small positive gain must be stable, i.e. ``a s^3 + b s^2 + c s + d`` Hurwitz
    (``b c > a d``, residue ``K_w/d > 0``). If that fails nothing is certified and 0.0 is
    returned. The plot point at ``omega_0`` (on the grid) lies on the real axis for every
    slope, so the result is ``<=`` eq. (17) ``=`` :func:`kvs_max_hurwitz`.
    ``return_q=True`` returns ``(k, q_best)`` [Nm/rad, s].
    """
    K_d = float(K_d)
    g, a, b, c, d = (float(v) for v in _popov_gain_and_coefficients(plant, K_d))
    # critical-case conditions
    if not (d > 0 and g / d > 0 and ((a == 0.0 and b == 0.0) or b * c > a * d)):
        return (0.0, math.nan) if return_q else 0.0
    grid = _popov_frequency_grid(a, b, c, d)
    margin = lambda q: _popov_margin(plant, K_d, q, grid)  # noqa: E731
    w_lo, w_hi = grid[0], grid[-1]
    qs = np.concatenate([[0.0], np.geomspace(1e-3 / w_hi, 1e3 / w_lo, 61)])
    ms = np.array([margin(q) for q in qs])
    i = int(np.argmin(ms))
    q_best, m_best = float(qs[i]), float(ms[i])
    if m_best > 0.0:
        lo, hi = qs[max(i - 1, 0)], qs[min(i + 1, len(qs) - 1)]
        res = scipy.optimize.minimize_scalar(margin, bounds=(lo, hi), method="bounded",
                                             options={"xatol": 1e-12 + 1e-9 * hi})
        if res.fun < m_best:
            q_best, m_best = float(res.x), float(res.fun)
    # Every sample of f is exactly 0 or positive: the whole plot is right of the line.
    scale = max(abs(float(v)) for v in popov_plot(plant, K_d, 0.0))
    k = math.inf if m_best <= 1e-12 * scale else 1.0 / m_best
    return (k, q_best) if return_q else k


# ============================================================================ linear checks
def _bisect_stability_edge(is_stable, lo: float, hi: float, n_scan: int = 121, rtol: float = 1e-10):
    """First stable->unstable edge of ``is_stable(x)`` on ``[lo, hi]`` (log scan then bisection).

    Returns ``0.0`` if the smallest scanned value is already unstable and ``inf`` if every
    scanned value up to ``hi`` is stable.
    """
    xs = np.geomspace(lo, hi, n_scan)
    prev = None
    for x in xs:
        if not is_stable(x):
            if prev is None:
                return 0.0
            lo_, hi_ = prev, float(x)
            while hi_ - lo_ > rtol * hi_:
                mid = math.sqrt(lo_ * hi_)
                if is_stable(mid):
                    lo_ = mid
                else:
                    hi_ = mid
            return lo_  # the largest value known to be stable
        prev = float(x)
    return math.inf


def kvs_max_hurwitz(plant: JointPlant, K_d: float, kvs_hi: float = 1e6, kvs_lo: float = 1e-6) -> float:
    """Largest constant ``K_vs`` with ``a s^4 + b s^3 + c s^2 + d s + K_w K_vs`` Hurwitz [Nm/rad].

    Found from the polynomial's roots (``numpy.roots``) by a log scan from ``kvs_lo`` and a
    bisection on the sign of the largest real part, independent of eq. (17) (which it
    reproduces when (17) is positive). ``0.0`` when no positive stiffness is stabilising
    (eq. (17) negative), ``inf`` when stable up to ``kvs_hi``. Rigid joint: the polynomial is
    ``(J_m + J_l) s^2 + (B_m + B_l + K_d) s + K_vs``.
    """
    K_d = float(K_d)
    g, a, b, c, d = (float(v) for v in _popov_gain_and_coefficients(plant, K_d))

    def stable(kvs):
        r = np.roots([a, b, c, d, g * kvs])
        return bool(np.max(r.real) < 0.0)

    return _bisect_stability_edge(stable, kvs_lo, kvs_hi)


def plant_state_space(plant: JointPlant):
    """Open-loop ``(A, B, C_motor, C_load)`` of the motor-wire-load ODEs, input ``tau_out``.

    Compliant joint, state ``x = [theta_m, omega_m, theta_l, omega_l]``::

        J_m domega_m/dt = tau_out - B_m omega_m - K_w (theta_m - theta_l) - c_w (omega_m - omega_l)
        J_l domega_l/dt = K_w (theta_m - theta_l) + c_w (omega_m - omega_l) - B_l omega_l

    (paper eqs. (1), (3), (4), (6) without Coulomb terms, plus the optional wire damper).
    Rigid joint: ``x = [theta, omega]``, ``(J_m + J_l) domega/dt = tau_out - (B_m + B_l) omega``
    and ``C_motor = C_load``. ``C_*`` pick ``[angle, velocity]`` of that side.
    """
    if plant.rigid:
        J, B = plant.J_m + plant.J_l, plant.B_m + plant.B_l
        A = np.array([[0.0, 1.0], [0.0, -B / J]])
        Bm = np.array([[0.0], [1.0 / J]])
        C = np.eye(2)
        return A, Bm, C, C.copy()
    J_m, B_m, J_l, B_l, K, c = plant.J_m, plant.B_m, plant.J_l, plant.B_l, plant.K_w, plant.c_w
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-K / J_m, -(B_m + c) / J_m, K / J_m, c / J_m],
        [0.0, 0.0, 0.0, 1.0],
        [K / J_l, c / J_l, -K / J_l, -(B_l + c) / J_l],
    ])
    Bm = np.array([[0.0], [1.0 / J_m], [0.0], [0.0]])
    C_motor = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    C_load = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return A, Bm, C_motor, C_load


def closed_loop_matrix(plant: JointPlant, K_vs: float, K_d: float, feedback: str = "load") -> np.ndarray:
    """Continuous closed-loop state matrix under the joint PD ``tau_out = -K_vs theta - K_d omega``.

    ``feedback='load'``: ``theta_l, omega_l`` (the paper's eq. (13) loop); ``'motor'``:
    ``theta_m, omega_m`` (collocated, what the robot's motor-side encoders give).
    """
    _check_feedback(feedback)
    A, B, C_m, C_l = plant_state_space(plant)
    C = C_m if feedback == "motor" else C_l
    Kfb = np.array([[float(K_vs), float(K_d)]])
    return A - B @ Kfb @ C


def max_real_eig(plant: JointPlant, K_vs: float, K_d: float, feedback: str = "load") -> float:
    """Largest real part of the eigenvalues of :func:`closed_loop_matrix` [1/s]."""
    return float(np.max(np.linalg.eigvals(closed_loop_matrix(plant, K_vs, K_d, feedback)).real))


def kvs_max_eig(plant: JointPlant, K_d: float, feedback: str = "load", kvs_hi: float = 1e6,
                kvs_lo: float = 1e-6) -> float:
    """Largest ``K_vs`` [Nm/rad] keeping the continuous loop stable, by eigenvalues + bisection.

    ``inf`` when stable up to ``kvs_hi`` (the usual answer for collocated ``'motor'``
    feedback, which is passive), ``0.0`` when unstable already at ``kvs_lo``.
    """
    _check_feedback(feedback)
    return _bisect_stability_edge(lambda k: max_real_eig(plant, k, K_d, feedback) < 0.0, kvs_lo, kvs_hi)


# ============================================================================ discrete time
@functools.lru_cache(maxsize=64)
def _zoh(plant: JointPlant, T_s: float):
    """Exact zero-order-hold discretisation ``(A_d, B_d)`` of :func:`plant_state_space` (cached)."""
    A, B, _, _ = plant_state_space(plant)
    n = A.shape[0]
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(n), np.zeros((n, 1))), T_s, method="zoh")
    Ad.setflags(write=False)
    Bd.setflags(write=False)
    return Ad, Bd


def _discrete_closed_loop(plant, K_vs, K_d, T_s, feedback, delay_steps) -> np.ndarray:
    _check_feedback(feedback)
    n_delay = int(delay_steps)
    if n_delay < 0:
        raise ValueError("delay_steps must be >= 0")
    if not T_s > 0:
        raise ValueError("T_s must be > 0")
    Ad, Bd = _zoh(plant, float(T_s))
    _, _, C_m, C_l = plant_state_space(plant)
    C = C_m if feedback == "motor" else C_l
    n = Ad.shape[0]
    Kx = np.array([[float(K_vs), float(K_d)]]) @ C  # v_k = -Kx x_k
    if n_delay == 0:
        return Ad - Bd @ Kx
    # state [x_k, v_{k-1}, ..., v_{k-n}], torque applied over [k, k+1) is v_{k-n}
    N = n + n_delay
    M = np.zeros((N, N))
    M[:n, :n] = Ad
    M[:n, N - 1:N] = Bd
    M[n:n + 1, :n] = -Kx
    for i in range(1, n_delay):
        M[n + i, n + i - 1] = 1.0
    return M


def discrete_stability(plant: JointPlant, K_vs: float, K_d: float, T_s: float = 1e-3,
                       feedback: str = "motor", delay_steps: int = 1) -> float:
    """Spectral radius of the sampled PD loop (stable iff ``< 1``).

    The plant (:func:`plant_state_space`) is discretised exactly with a zero-order hold at
    ``T_s`` [s]. At sample ``k`` the controller reads the ``feedback`` side's angle and velocity
    (ideal sampled measurements) and computes ``v_k = -K_vs theta_k - K_d omega_k``; with
    ``delay_steps = 1`` that torque is applied over the *next* period (one-sample computational
    delay, host to motor boards), with 0 it is applied at once.
    """
    M = _discrete_closed_loop(plant, K_vs, K_d, T_s, feedback, delay_steps)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def kd_max_discrete(plant: JointPlant, K_vs: float, T_s: float = 1e-3, feedback: str = "motor",
                    delay_steps: int = 1, kd_hi: float = 1e4, kd_lo: float = 1e-4) -> float:
    """Largest ``K_d`` [Nm s/rad] with :func:`discrete_stability` ``< 1``, by log scan + bisection.

    The edge of the stable range that starts at the smallest stable scanned ``K_d``; ``0.0``
    when no scanned value is stable (e.g. ``K_vs`` itself too large for the sampled loop),
    ``inf`` when stable up to ``kd_hi``. Compare with :func:`kd_rule_of_thumb`.
    """
    def stable(kd):
        return discrete_stability(plant, K_vs, kd, T_s, feedback, delay_steps) < 1.0

    xs = np.geomspace(kd_lo, kd_hi, 121)
    first = next((i for i, x in enumerate(xs) if stable(x)), None)
    if first is None:
        return 0.0
    return _bisect_stability_edge(stable, float(xs[first]), kd_hi, n_scan=121 - first)


def kd_rule_of_thumb(plant: JointPlant, T_s: float = 1e-3, feedback: str = "motor") -> float:
    """The rule-of-thumb derivative-gain limit of a sampled PD loop, ``2 J / T`` [Nm s/rad].

    ``J`` is the inertia the controller sees at high frequency: ``J_m`` on the motor side of a
    compliant joint, ``J_l`` on its load side, ``J_m + J_l`` on a rigid joint. It is the exact
    limit of a pure inertia with no delay; one sample of delay halves it (``J/T``).
    """
    _check_feedback(feedback)
    if plant.rigid:
        J = plant.J_m + plant.J_l
    else:
        J = plant.J_m if feedback == "motor" else plant.J_l
    return 2.0 * J / T_s


# ============================================================================ Cartesian -> joint
def joint_gains_from_cartesian(k_cart, jac_radial_sq):
    """Joint-space diagonal gain ``k_joint = k_cart (J^T J)_jj`` of isotropic Cartesian gains.

    The compliance law (paper eq. (9)) ``tau = J^T K (x_des - x)`` with ``K = k I_3`` has the
    joint stiffness matrix ``k J^T J``; its diagonal entry for joint ``j`` is ``k`` times the
    squared norm of Jacobian column ``j`` (``jac_radial_sq``, m^2/rad^2). Works for stiffness
    (N/m -> Nm/rad) and damping (N s/m -> Nm s/rad); broadcasts.
    """
    return _scalar_or_array(np.asarray(k_cart, dtype=float) * np.asarray(jac_radial_sq, dtype=float))


def nominal_jacobian_column_norms_sq(l1: float, l2: float, q: Sequence[float], d_span: float = 0.0,
                                     side: int = 1) -> np.ndarray:
    """Squared foot-Jacobian column norms ``[span, swing, knee]`` [m^2/rad^2] at joint angles ``q``.

    For the equivalent leg of docs/ARCHITECTURE.md,
    ``p = Rx(q0) ([0, side d_span, 0] + Ry(q1) [0, 0, -l1] + Ry(q1 + q2) [0, 0, -l2])``:
    the knee column is the planar link ``l2`` (norm^2 ``l2^2``), the swing column has norm^2
    ``r^2 = l1^2 + l2^2 + 2 l1 l2 cos q2`` (the radial length), the span column is the foot's
    distance from the x axis, ``d_span^2 + (l1 cos q1 + l2 cos(q1 + q2))^2``. A stand-in until
    the caller passes the kinematics module's Jacobian; derived by hand from the formula above.
    """
    q0, q1, q2 = (float(v) for v in q)
    del q0  # a rotation about x does not change these norms
    z = l1 * math.cos(q1) + l2 * math.cos(q1 + q2)
    return np.array([
        (side * d_span) ** 2 + z * z,
        l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(q2),
        l2 * l2,
    ])


# ============================================================================ report
def _json_num(x):
    x = float(x)
    if math.isinf(x) or math.isnan(x):
        return None
    return x


@dataclass(frozen=True)
class StabilityReport:
    """Result of :func:`analyse` for one joint (joint-space gains, SI units).

    Per ``kd`` entry (same order): ``kvs_max`` (eq. (17), may be negative), ``kvs_max_popov``
    (certified sector), ``kvs_max_hurwitz`` (linear load-side bound), ``kvs_max_motor_side``
    (eigenvalues, collocated feedback); ``kd_limit_eq17`` where eq. (17) changes sign. ``inf`` is kept here; :meth:`to_dict` writes it as
    ``None`` and flags it in ``unbounded``. ``discrete`` holds one entry per ``(kvs, kd)``
    corner. ``stable``: every corner inside the bound of ``feedback`` (the loop the robot
    runs) and the sampled loop's spectral radius < 1. ``stable_load_side_eq17``: every corner
    below eq. (17), the paper's criterion.
    """

    params: dict
    kd: tuple
    kvs: tuple
    kvs_max: tuple
    kvs_max_popov: tuple
    kvs_max_hurwitz: tuple
    kvs_max_motor_side: tuple
    kd_limit_eq17: float
    discrete: tuple
    kd_max_discrete: tuple
    kd_rule_of_thumb: float
    wire_mode_hz: float
    T_s: float
    delay_steps: int
    feedback: str
    stable: bool
    stable_load_side_eq17: bool
    messages: tuple
    c_w: float = 0.0

    def to_dict(self) -> dict:
        """JSON-ready dict (no numpy types, no inf/NaN: ``None`` plus the ``unbounded`` flags)."""
        lists = ("kvs_max", "kvs_max_popov", "kvs_max_hurwitz", "kvs_max_motor_side", "kd_max_discrete")
        unbounded: dict[str, list[bool] | bool] = {k: [bool(math.isinf(v) and v > 0) for v in getattr(self, k)]
                                                 for k in lists}
        out: dict[str, Any] = {
            "params": {k: _json_num(v) for k, v in self.params.items()},
            "rigid": bool(math.isinf(self.params["K_w"])),
            "c_w": float(self.c_w),
            "kd": [float(v) for v in self.kd],
            "kvs": [float(v) for v in self.kvs],
        }
        for k in lists:
            out[k] = [_json_num(v) for v in getattr(self, k)]
        out["kd_limit_eq17"] = _json_num(self.kd_limit_eq17)
        unbounded["kd_limit_eq17"] = bool(math.isinf(self.kd_limit_eq17))
        out["unbounded"] = unbounded
        out["unbounded_note"] = "null in a kvs_max*/kd_max_discrete list means +inf (flagged in 'unbounded')"
        out["discrete"] = [dict(e) for e in self.discrete]
        out["kd_rule_of_thumb"] = float(self.kd_rule_of_thumb)
        out["wire_mode_hz"] = _json_num(self.wire_mode_hz)
        out["nyquist_hz"] = 0.5 / float(self.T_s)
        out["T_s"] = float(self.T_s)
        out["delay_steps"] = int(self.delay_steps)
        out["feedback"] = self.feedback
        out["stable"] = bool(self.stable)
        out["stable_load_side_eq17"] = bool(self.stable_load_side_eq17)
        out["messages"] = list(self.messages)
        return out


def _fmt(x: float) -> str:
    return "inf" if math.isinf(x) and x > 0 else f"{x:.4g}"


def analyse(plant: JointPlant, kd_values: Iterable[float], kvs_values: Iterable[float], T_s: float = 1e-3,
            feedback: str = "motor", delay_steps: int = 1, kvs_hi: float = 1e6) -> StabilityReport:
    """Every check of this module for one joint over a gain schedule's corners.

    ``kd_values`` [Nm s/rad] and ``kvs_values`` [Nm/rad] are joint-space (e.g. the ends of the
    eq. (11)/(12) schedules, ``K_vs1, K_vs1 + K_vs2`` and ``K_d1, K_d1 + K_d2``, mapped with
    :func:`joint_gains_from_cartesian`). ``feedback`` is the loop the robot runs (motor-side
    encoders: ``'motor'``). A plant with wire damping gets the paper's criteria on its
    undamped version (said in ``messages``) and the eigenvalue/discrete checks on itself.
    """
    _check_feedback(feedback)
    kd = tuple(float(v) for v in kd_values)
    kvs = tuple(float(v) for v in kvs_values)
    if not kd or not kvs:
        raise ValueError("analyse needs at least one K_d and one K_vs value")
    msgs: list[str] = []
    paper = plant
    if plant.c_w != 0.0:
        paper = JointPlant(plant.J_m, plant.B_m, plant.J_l, plant.B_l, plant.K_w)
        msgs.append(f"wire damping c_w = {plant.c_w:.4g} Nm s/rad is not in the paper's model: eqs. (13)-(17), "
                    "Popov and Hurwitz bounds use the undamped wire; eigenvalue and discrete checks include it")

    k17 = tuple(float(v) for v in np.atleast_1d(kvs_max_closed_form(paper, np.array(kd))))
    kpop = tuple(kvs_max_popov(paper, k) for k in kd)
    khur = tuple(kvs_max_hurwitz(paper, k, kvs_hi=kvs_hi) for k in kd)
    kmot = tuple(kvs_max_eig(plant, k, "motor", kvs_hi=kvs_hi) for k in kd)
    if feedback == "motor":
        bound_used = kmot
    else:
        bound_used = tuple(kvs_max_eig(plant, k, "load", kvs_hi=kvs_hi) for k in kd)

    kd17 = kd_limit_eq17(paper)
    if any(b < 0 for b in k17):
        msgs.append(f"eq. (17) is positive only for K_d < {kd17:.4g} Nm s/rad"
                    + (" (no K_d >= 0 at all)" if kd17 <= 0 else ""))
    for k, b17, bp, bh, bm in zip(kd, k17, kpop, khur, kmot, strict=True):
        if b17 < 0:
            msgs.append(f"eq. (17) is negative for K_d = {k:.4g} Nm s/rad (K_vs,max = {b17:.4g} Nm/rad): "
                        "no stabilising stiffness under load-side feedback")
        else:
            msgs.append(f"K_d = {k:.4g} Nm s/rad: eq. (17) K_vs,max = {_fmt(b17)} Nm/rad, Hurwitz {_fmt(bh)}, "
                        f"Popov-certified sector (0, {_fmt(bp)}) Nm/rad")
        if math.isinf(bm) and (b17 < math.inf):
            msgs.append(f"K_d = {k:.4g} Nm s/rad: motor-side (collocated) feedback is stable for every K_vs up "
                        f"to {kvs_hi:.3g} Nm/rad in continuous time, where the load-side criterion allows "
                        f"{'none' if b17 < 0 else 'K_vs < ' + _fmt(b17)}: the two feedbacks disagree")
        elif not math.isinf(bm):
            msgs.append(f"K_d = {k:.4g} Nm s/rad: motor-side continuous loop stable only for K_vs < {_fmt(bm)} Nm/rad")

    rule = kd_rule_of_thumb(plant, T_s, feedback)
    disc = []
    stable = True
    stable17 = True
    for ks in kvs:
        for i, k in enumerate(kd):
            rho = discrete_stability(plant, ks, k, T_s, feedback, delay_steps)
            inside = ks < bound_used[i]
            ok = inside and rho < 1.0
            disc.append({"kvs": ks, "kd": k, "spectral_radius": float(rho), "discrete_stable": bool(rho < 1.0),
                         "inside_continuous_bound": bool(inside), "stable": bool(ok)})
            stable &= ok
            stable17 &= ks < k17[i]
            if not ok:
                why = []
                if not inside:
                    why.append(f"continuous {feedback}-side bound K_vs < {_fmt(bound_used[i])} Nm/rad")
                if rho >= 1.0:
                    why.append(f"sampled loop spectral radius {rho:.4f} >= 1 at T_s = {T_s:g} s")
                msgs.append(f"schedule corner K_vs={ks:.4g} Nm/rad, K_d={k:.4g} Nm s/rad leaves the stable range: "
                            + "; ".join(why))
    if plant.c_w != 0.0:
        bad = [(ks, k) for ks in kvs for k in kd
               if discrete_stability(paper, ks, k, T_s, feedback, delay_steps) >= 1.0]
        if bad:
            msgs.append("without the wire damping (the paper's undamped wire) the sampled loop is unstable at "
                        + ", ".join(f"(K_vs={a:.4g}, K_d={b:.4g})" for a, b in bad)
                        + ": stability of the 1 kHz loop relies on c_w")
    kdd = tuple(kd_max_discrete(plant, ks, T_s, feedback, delay_steps) for ks in kvs)
    for ks, kmax in zip(kvs, kdd, strict=True):
        msgs.append(f"K_vs = {ks:.4g} Nm/rad: sampled {feedback}-side loop (T_s = {T_s:g} s, {delay_steps} sample "
                    f"delay) needs K_d < {_fmt(kmax)} Nm s/rad (rule of thumb 2 J/T = {rule:.4g})")
        if max(kd) >= kmax:
            msgs.append(f"K_d = {max(kd):.4g} Nm s/rad exceeds the discrete-time limit {_fmt(kmax)} Nm s/rad "
                        f"at K_vs = {ks:.4g} Nm/rad")
    wm_hz = plant.wire_mode_radps / (2 * math.pi)
    if not plant.rigid and wm_hz >= 0.5 / T_s:
        msgs.append(f"wire mode {wm_hz:.4g} Hz is above the {0.5 / T_s:.4g} Hz Nyquist limit of the outer loop")
    msgs.append(("stable" if stable else "NOT stable") + f" with {feedback}-side feedback (the loop the robot "
                f"runs) at every schedule corner; paper's load-side eq. (17) criterion: "
                + ("met" if stable17 else "not met"))
    return StabilityReport(
        params=paper.params(), kd=kd, kvs=kvs, kvs_max=k17, kvs_max_popov=kpop, kvs_max_hurwitz=khur,
        kvs_max_motor_side=kmot, kd_limit_eq17=kd17, discrete=tuple(disc), kd_max_discrete=kdd, kd_rule_of_thumb=rule,
        wire_mode_hz=wm_hz, T_s=float(T_s), delay_steps=int(delay_steps), feedback=feedback,
        stable=bool(stable), stable_load_side_eq17=bool(stable17), messages=tuple(msgs), c_w=plant.c_w,
    )


def analyse_joint(robot, joint: str | int = "knee", kvs_cart: Sequence[float] = (500.0, 1000.0),
                  kd_cart: Sequence[float] = (50.0, 150.0), jac_col_sq: float | None = None,
                  wire_damping: bool = True, feedback: str = "motor", delay_steps: int = 1) -> StabilityReport:
    """:func:`analyse` for one joint type of the robot config with Cartesian gains [N/m, N s/m].

    Defaults are the paper's nonlinear controller ranges (experiments: ``K_vs`` 500-1000 N/m,
    ``K_d`` 50-150 N s/m). ``jac_col_sq`` is that joint's ``(J^T J)_jj`` at the nominal
    stance; by default :func:`nominal_jacobian_column_norms_sq` at ``robot.leg.stand_q_rad``.
    ``T_s`` is the outer loop period ``1 / robot.outer_loop.rate_hz``. ``wire_damping``
    (default True: the robot as configured, ``robot.wire.damping_ratio``) adds the wire damper
    to the eigenvalue and discrete checks; the paper's criteria always use the undamped wire,
    and a message says when the sampled loop's stability relies on that damping.
    """
    j = _joint_index(joint)
    plant = JointPlant.from_robot(robot, j, wire_damping=wire_damping)
    if jac_col_sq is None:
        jac_col_sq = float(nominal_jacobian_column_norms_sq(
            robot.leg.l1_m, robot.leg.l2_m, robot.leg.stand_q_rad, robot.body.span_offset_m)[j])
    kvs = [float(joint_gains_from_cartesian(k, jac_col_sq)) for k in kvs_cart]
    kd = [float(joint_gains_from_cartesian(k, jac_col_sq)) for k in kd_cart]
    return analyse(plant, kd, kvs, T_s=1.0 / float(robot.outer_loop.rate_hz), feedback=feedback,
                   delay_steps=delay_steps)


def _scalar_or_array(x):
    a = np.asarray(x, dtype=float)
    return float(a) if a.ndim == 0 else a
