"""Active compliance/impedance law, paper eq. (9), with the nonlinear gains of eqs. (10)-(12).

Paper eq. (9): ``tau_ref = J^T [K_vs,m (x_des - x) + K_d,m (xdot_des - xdot)] + tau_alpha``.
This module computes the bracketed spring-damper term; the feed-forward ``tau_alpha``
(paper eq. (7)) is added by :mod:`scitdog_cli.control.feedforward` / the leg controller.

* ``K_vs,m = k_vs I3`` and ``K_d,m = k_d I3``: the paper's diagonal matrices, isotropic, with
  the scalar gains scheduled on the leg's radial coordinate (Sec. 3.C): the stiffness on the
  radial error ``e_r = x_des^r - x^r`` (paper eq. (11)), the damping on the radial rate error
  ``edot_r = xdot_des^r - xdot^r`` (paper eq. (12)).
* The stiffness schedule applies to all three joints. The damping schedule applies to the hip
  swing and knee; the hip span sees impacts from both sides, so its damping is a constant
  (default: the damping schedule's midpoint ``(lo + hi)/2``, i.e. ``K_d1 + K_d2/2``).
  Because the gain matrices are isotropic, ``J^T (k edot) = k J^T edot``: the span joint's
  damping torque is ``k_span (J^T edot)_span``, the other joints' ``k_d (J^T edot)_j``.
* Wire compensation (paper eq. (10)): with ``K_w_cart`` given, the scheduled stiffness is the
  *desired* one ``k_des`` and the commanded ``k_vs = k_des K_w / (K_w - k_des)``. A bounded
  schedule whose maximum is not below ``K_w`` is refused at construction; an unbounded one
  (exponential spring) has ``k_des`` capped at ``K_w / 2``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np

from .. import N_LEGS, _kernels
from ..model.kinematics import LegGeometry, LegKinematics, as_q, dr_dq, foot_jacobian
from .gains import make_schedule, wire_compensation

if TYPE_CHECKING:
    from ..model.leg_dynamics import LegModelKinematics

__all__ = ["ComplianceLaw", "radial_wire_stiffness", "joint_space_gains"]


class ComplianceLaw:
    """Virtual spring-damper at each foot, paper eq. (9), for the four legs.

    ``compute(q, dq, x_des, xd_des)`` once per outer cycle (1 kHz). Results are written into
    preallocated public arrays (overwritten each call; keep references, not copies):

    ``x, xd`` (4, 3) foot position/velocity from ``q, dq`` (FK and ``J dq``), relative to the hip;
    ``e, edot`` (4, 3) ``x_des - x``, ``xd_des - xd``;
    ``r, rdot, r_des, rdot_des`` (4,) radial coordinate of the foot and of the target;
    ``e_r, edot_r`` (4,) radial error and rate error (desired minus actual);
    ``k_des`` (4,) scheduled stiffness, ``k_vs`` (4,) commanded stiffness (= ``k_des`` without
    wire compensation), ``k_d`` (4,) scheduled damping, ``k_span`` (4,) span damping;
    ``J`` (4, 3, 3) foot Jacobian; ``tau_spring``, ``tau_damper``, ``tau`` (4, 3) Nm.

    ``q`` is whatever the caller uses for kinematics (motor-side encoders, or the knee angle
    corrected by the wire twist). ``stiffness``/``damping`` are schedules from
    :mod:`scitdog_cli.control.gains` or config dicts. ``K_w_cart`` (scalar or (4,), N/m):
    enable wire compensation with this radial wire stiffness (see :func:`radial_wire_stiffness`).

    ``kinematics``: an object with :class:`LegKinematics`'s interface (``update``,
    ``radial_of_point``, ``p, J, pdot, r, rdot``) to share with other users of the same
    kinematics (e.g. :class:`~scitdog_cli.model.leg_dynamics.LegModelKinematics`, which also
    serves the feed-forward's gravity and Coriolis terms). ``outputs``: optional arrays to
    compute into instead of fresh ones (name -> array of the public array's size, e.g. views
    into a log row), for any of ``e_r, edot_r, r_des, rdot_des, k_vs, k_d, tau_spring,
    tau_damper, tau``.
    """

    _OUTPUTS = ("e_r", "edot_r", "r_des", "rdot_des", "k_vs", "k_d", "tau_spring", "tau_damper", "tau")

    def __init__(self, geom: LegGeometry, stiffness, damping, span_damping_const=None, K_w_cart=None,
                 *, kinematics=None, outputs=None):
        self.geom = geom
        self.stiffness = make_schedule(stiffness)
        self.damping = make_schedule(damping)
        if span_damping_const is None or span_damping_const < 0:
            lo, hi = self.damping.bounds()
            span_damping_const = 0.5 * (lo + hi)
        if not np.isfinite(span_damping_const):
            raise ValueError(f"ComplianceLaw: span damping must be finite, got {span_damping_const}")
        self.span_damping_const = float(span_damping_const)
        if K_w_cart is None:
            self.K_w_cart = None
        else:
            K_w = np.broadcast_to(np.asarray(K_w_cart, dtype=float), (N_LEGS,)).copy()
            if np.any(~np.isfinite(K_w) | (K_w <= 0)):
                raise ValueError(f"ComplianceLaw: K_w_cart must be finite and > 0 N/m, got {K_w}")
            lo, hi = self.stiffness.bounds()
            if np.isfinite(hi) and np.any(hi >= K_w):
                raise ValueError(f"ComplianceLaw: the stiffness schedule reaches {hi:g} N/m, not below the "
                                 f"radial wire stiffness {K_w.min():g} N/m (paper eq. (10) needs K_des < K_w)")
            K_w.setflags(write=False)
            self.K_w_cart = K_w
        # An unbounded schedule (exponential spring without e_max_m) would reach K_w at some
        # error and eq. (10) would blow up: with wire compensation its desired stiffness is
        # capped at K_w / 2 (where eq. (10) doubles it; the motors saturate long before).
        self._k_des_cap = None
        if self.K_w_cart is not None and not np.isfinite(self.stiffness.bounds()[1]):
            self._k_des_cap = 0.5 * self.K_w_cart

        self._kin = LegKinematics(geom) if kinematics is None else kinematics
        self.x = self._kin.p
        self.xd = self._kin.pdot
        self.J = self._kin.J
        self.r = self._kin.r
        self.rdot = self._kin.rdot
        outs = dict(outputs or {})
        unknown = set(outs) - set(self._OUTPUTS)
        if unknown:
            raise ValueError(f"ComplianceLaw: unknown outputs {sorted(unknown)}")

        def buf(name, shape):
            a = outs.get(name)
            if a is None:
                return np.zeros(shape)
            v = a.reshape(shape)
            if not np.shares_memory(v, a):
                raise ValueError(f"ComplianceLaw: output {name!r} cannot be viewed as {shape}")
            return v

        z3 = lambda: np.zeros((N_LEGS, 3))  # noqa: E731
        self.e, self.edot = z3(), z3()
        self.r_des, self.rdot_des = buf("r_des", N_LEGS), buf("rdot_des", N_LEGS)
        self.e_r, self.edot_r = buf("e_r", N_LEGS), buf("edot_r", N_LEGS)
        self.k_des, self.k_vs, self.k_d = np.zeros(N_LEGS), buf("k_vs", N_LEGS), buf("k_d", N_LEGS)
        self.k_span = np.full(N_LEGS, self.span_damping_const)
        self.tau_spring = buf("tau_spring", (N_LEGS, 3))
        self.tau_damper = buf("tau_damper", (N_LEGS, 3))
        self.tau = buf("tau", (N_LEGS, 3))
        # views for in-place matmul / broadcasting (created once)
        self._ke = z3()
        self._ke_row = self._ke[:, None, :]
        self._edot_row = self.edot[:, None, :]
        self._tau_spring_row = self.tau_spring[:, None, :]
        self._tau_damper_row = self.tau_damper[:, None, :]
        self._k_vs_col = self.k_vs[:, None]
        self._k_d_col = self.k_d[:, None]
        self._k_ge = np.zeros(N_LEGS, dtype=bool)
        self._no_ge = bytes(N_LEGS)
        self._tau_damper_span = self.tau_damper[:, 0]
        self._tau_damper_rest = self.tau_damper[:, 1:]

    def compute(self, q, dq, x_des, xd_des) -> np.ndarray:
        """One outer cycle of paper eq. (9) (without ``tau_alpha``); returns ``self.tau`` (4, 3)."""
        self._kin.update(q, dq)
        return self.compute_shared(x_des, xd_des)

    def compute_shared(self, x_des, xd_des) -> np.ndarray:
        """:meth:`compute` after the caller has updated the shared ``kinematics`` itself."""
        if self.use_kernel and getattr(self._kin, "use_kernel", False) and hasattr(self._kin, "_SD"):
            return self._compute_shared_kernel(x_des, xd_des)
        return self._compute_shared_numpy(x_des, xd_des)

    #: run the elementwise parts of :meth:`compute_shared` in :mod:`scitdog_cli._kernels`
    #: (numba) when available and the kinematics is a kernel-backed ``LegModelKinematics``;
    #: the einsums, matmuls and gain schedules stay in numpy. Same results as the numpy path.
    use_kernel = _kernels.AVAILABLE

    def _compute_shared_kernel(self, x_des, xd_des) -> np.ndarray:
        kin = cast("LegModelKinematics", self._kin)     # compute_shared checked: kernel-backed
        k = _kernels
        d, ddot = kin.d_radial, kin.ddot_radial
        k.law_pre(x_des, xd_des, self.x, self.xd, self.e, self.edot, kin.sd_trig, kin.dq, d, ddot, kin.odot)
        np.einsum("ij,ij->i", d, ddot, out=self.rdot_des)
        np.einsum("ij,ij->i", d, d, out=self.r_des)
        k.law_mid(self.r_des, self.rdot_des, self.r, self.rdot, self.e_r, self.edot_r)
        self.stiffness.evaluate(self.e_r, out=self.k_des)
        if self.K_w_cart is None:
            np.copyto(self.k_vs, self.k_des)
            np.multiply(self.e, self._k_vs_col, out=self._ke)
        else:
            cap = self._k_des_cap
            if not k.law_wire(self.k_des, self.K_w_cart if cap is None else cap, cap is not None,
                              self.K_w_cart, self.k_vs, self.e, self._ke):
                wire_compensation(self.k_des, self.K_w_cart, out=self.k_vs)      # raises the ValueError
        self.damping.evaluate(self.edot_r, out=self.k_d)
        np.matmul(self._ke_row, self.J, out=self._tau_spring_row)
        np.matmul(self._edot_row, self.J, out=self._tau_damper_row)
        k.law_post(self.tau_spring, self.tau_damper, self.k_span, self.k_d, self.tau)
        return self.tau

    def _compute_shared_numpy(self, x_des, xd_des) -> np.ndarray:
        kin = self._kin
        np.subtract(x_des, self.x, out=self.e)
        np.subtract(xd_des, self.xd, out=self.edot)
        kin.radial_of_point(x_des, xd_des, self.r_des, self.rdot_des)
        np.subtract(self.r_des, self.r, out=self.e_r)
        np.subtract(self.rdot_des, self.rdot, out=self.edot_r)
        # gains: eq. (11)/(Fig. 6) on e_r, eq. (12) on edot_r, eq. (10) wire compensation
        self.stiffness.evaluate(self.e_r, out=self.k_des)
        if self.K_w_cart is None:
            np.copyto(self.k_vs, self.k_des)
        else:
            if self._k_des_cap is not None:
                np.minimum(self.k_des, self._k_des_cap, out=self.k_des)
            # paper eq. (10), wire_compensation()'s in-place branch inline (its check allocates)
            K_w = self.K_w_cart
            np.greater_equal(self.k_des, K_w, out=self._k_ge)
            if self._k_ge.tobytes() != self._no_ge:
                wire_compensation(self.k_des, K_w, out=self.k_vs)      # raises the ValueError
            kv = self.k_vs
            np.divide(self.k_des, K_w, out=kv)
            np.subtract(1.0, kv, out=kv)
            np.reciprocal(kv, out=kv)
            kv -= 1.0
            kv *= K_w
        self.damping.evaluate(self.edot_r, out=self.k_d)
        # spring: J^T (k_vs e), as the row vector (k_vs e)^T J
        np.multiply(self.e, self._k_vs_col, out=self._ke)
        np.matmul(self._ke_row, self.J, out=self._tau_spring_row)
        # damper: k (J^T edot) with k = k_span on the span joint, k_d on swing and knee
        np.matmul(self._edot_row, self.J, out=self._tau_damper_row)
        self._tau_damper_span *= self.k_span
        self._tau_damper_rest *= self._k_d_col
        np.add(self.tau_spring, self.tau_damper, out=self.tau)
        return self.tau


def radial_wire_stiffness(K_w, geom: LegGeometry, q_nominal) -> np.ndarray:
    """Knee wire stiffness (Nm/rad) mapped to the leg's radial direction (N/m), per leg (4,).

    A knee twist ``dq2`` moves the foot radially by ``dr = (dr/dq2) dq2`` and a radial force
    ``F`` loads the knee with ``tau = (dr/dq2) F``; the wire ``tau = K_w dq2`` therefore acts as
    a radial spring ``F = K_w / (dr/dq2)^2 dr`` at the nominal stance ``q_nominal`` ((3,) or
    (4, 3)). This is the ``K_w`` of paper eq. (10) in the units of the Cartesian ``K_des``.
    """
    q = np.broadcast_to(np.asarray(q_nominal, dtype=float), (N_LEGS, 3))
    g = dr_dq(q, geom)[:, 2]
    if np.any(np.abs(g) < 1e-9):
        raise ValueError("radial_wire_stiffness: the knee has no radial leverage at q_nominal "
                         "(leg straight or fully folded): pick a bent stance")
    return float(K_w) / g ** 2


def joint_space_gains(k_cart, q_nominal, geom: LegGeometry) -> np.ndarray:
    """Joint-space equivalents (4, 3) of an isotropic Cartesian gain ``k_cart`` (scalar or (4,)).

    The diagonal of ``J^T (k I3) J = k J^T J`` at ``q_nominal`` ((3,) or (4, 3)): the joint
    stiffness (Nm/rad) or damping (Nm s/rad) each joint feels from the virtual spring-damper.
    Used by the stability analysis (paper eqs. (13)-(17) are in joint space).
    """
    q = as_q(np.broadcast_to(np.asarray(q_nominal, dtype=float), (N_LEGS, 3)))
    J = foot_jacobian(q, geom)
    k = np.broadcast_to(np.asarray(k_cart, dtype=float), (N_LEGS,))
    return k[:, None] * np.einsum("lij,lij->lj", J, J)
