"""Model-based feed-forward torque, paper eq. (7).

    tau_alpha = (J_m + J_l) alpha_ref + tau_cfm + B_m omega_m + tau_cfl + B_l omega_l
                + tau_cor + tau_g

(the paper writes ``theta_ref`` where the desired joint acceleration ``alpha_ref`` is meant).
The acceleration comes from the planned (CPG) trajectory, never from differentiated encoders
(paper Sec. 2.B). The friction terms are paper eqs. (3) and (4), evaluated by
:mod:`scitdog_cli.model.motor_leg` (Coulomb terms with the smooth sign, against the motion):
the motor friction at each *motor's own* velocity, the load friction at the estimated load
velocity (paper eq. (8), :class:`scitdog_cli.control.estimator.LoadVelocityEstimator`).
``tau_cor`` and ``tau_g`` (Coriolis/centrifugal and gravity torques in joint space) are
computed by the caller from the leg model and passed in.

Everything here is joint space except the motor friction's argument. With the knee motor on
the hip (:mod:`scitdog_cli.model.transmission`, ``theta = T q``) the knee rotor turns at
``omega_knee + omega_swing``, so its friction is evaluated there, ``f_m = tau_fm(T omega)``,
and enters joint space as ``T^T f_m``: the knee motor's friction on the knee *and* on the
swing (which carries the knee motor), each hip motor's on its own joint. Evaluating it at the
joint-space knee velocity instead (as before) compensated the knee motor's friction at the wrong
velocity and gave the swing motor a spurious relay-like torque of up to ``tau_cfm`` after the
``T^-T`` map to the motors. ``friction_motor_Nm`` is that joint-space ``T^T f_m``.
"""
from __future__ import annotations

import numpy as np

from scitdog_cli import _kernels
from scitdog_cli.model.motor_leg import MotorLegParams, load_friction, motor_friction
from scitdog_cli.model.transmission import KneeDrive

__all__ = ["FeedForward"]


class FeedForward:
    """Paper eq. (7), vectorised over joints, writing into preallocated public arrays.

    After :meth:`compute`: ``inertia_Nm``, ``friction_motor_Nm``, ``friction_load_Nm``,
    ``coriolis_Nm``, ``gravity_Nm`` and their sum ``total_Nm`` (all shape (n,)).
    """

    def __init__(self, params: MotorLegParams, n: int | None = None, drive: KneeDrive | None = None):
        """``n`` defaults to ``params.n`` (12 for the robot); a mismatch is an error. ``drive``:
        the knee drive (joint-space arrays of whole legs, n = 3 k); None: every motor on its joint."""
        n = params.n if n is None else int(n)
        if params.n != n:
            raise ValueError(f"FeedForward: params have {params.n} joints, n={n}")
        if drive is not None and drive.coupled and n % 3:
            raise ValueError(f"FeedForward: a coupled knee drive needs whole legs (n = 3 k), n={n}")
        self.params = params
        self.n = int(n)
        self.drive = drive if drive is not None and drive.coupled else None
        self._omega_motor = np.zeros(n)     # the motors' own velocities T omega (scratch)
        self._J = np.asarray(params.J_m + params.J_l, float)
        self.inertia_Nm = np.zeros(n)
        self.friction_motor_Nm = np.zeros(n)
        self.friction_load_Nm = np.zeros(n)
        self.coriolis_Nm = np.zeros(n)
        self.gravity_Nm = np.zeros(n)
        self.total_Nm = np.zeros(n)
        self._work = np.zeros(n)
        # friction functions with an array eps avoid a scalar allocation per ufunc call
        eps = params.coulomb_eps_radps
        self._fparams = params if eps <= 0 else _ArrayEpsParams(params)
        fp = self._fparams
        self._shape = (n,)
        self._th_m, self._th_l = np.zeros(n), np.zeros(n)
        self._kargs_cache = tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), (n,)))
                                  for v in (fp.tau_cfm, fp.tau_cfl, fp.B_m, fp.B_l))
        self._J = np.ascontiguousarray(np.broadcast_to(self._J, (n,)))

    def compute(self, alpha_ref, omega_m, omega_l_hat, tau_cor=0.0, tau_g=0.0) -> np.ndarray:
        """Feed-forward torque ``tau_alpha`` (n,) of paper eq. (7); returns ``total_Nm``.

        alpha_ref [rad/s^2] planned joint acceleration; omega_m [rad/s] measured motor
        velocity in joint space (the encoders mapped to the joints); omega_l_hat [rad/s] estimated
        load velocity; tau_cor, tau_g [Nm] Coriolis and gravity compensation torques (scalars
        or (n,); ``None`` means 0).
        """
        if self.drive is not None:        # each motor's own velocity: T omega (module docstring)
            omega_m = self.drive.joint_to_motor(omega_m, out=self._omega_motor)
        if self._kargs is not None and tau_cor is not None and tau_g is not None:
            fp = self._fparams
            th_m, th_l = self._th_m, self._th_l
            np.divide(omega_m, fp.coulomb_eps_radps, out=th_m)        # coulomb()'s numpy calls
            np.tanh(th_m, out=th_m)
            np.divide(omega_l_hat, fp.coulomb_eps_radps, out=th_l)
            np.tanh(th_l, out=th_l)
            if (getattr(alpha_ref, "shape", None) == self._shape and getattr(tau_cor, "shape", None) == self._shape
                    and getattr(tau_g, "shape", None) == self._shape):
                k = self._kargs
                _kernels.feedforward(self._J, alpha_ref, omega_m, omega_l_hat, th_m, th_l, k[0], k[1], k[2], k[3],
                                     tau_cor, tau_g, self.inertia_Nm, self.friction_motor_Nm,
                                     self.friction_load_Nm, self.coriolis_Nm, self.gravity_Nm, self.total_Nm,
                                     self._work)
                return self._couple_motor_friction()
        self._compute_numpy(alpha_ref, omega_m, omega_l_hat, tau_cor, tau_g)
        return self._couple_motor_friction()

    def _couple_motor_friction(self) -> np.ndarray:
        """``friction_motor_Nm`` (computed per motor) -> joint space ``T^T f_m``: the knee motor's
        friction also acts on the swing that carries it (added to ``total_Nm`` likewise)."""
        if self.drive is not None:          # strided views: in place on any 1-D array
            fm, tot = self.friction_motor_Nm, self.total_Nm
            fm[1::3] += fm[2::3]
            tot[1::3] += fm[2::3]
        return self.total_Nm

    #: compute :meth:`compute` in :func:`scitdog_cli._kernels.feedforward` (numba) when available
    #: (the tanh of the smooth Coulomb sign stays in numpy); the numpy code is the reference
    #: and the fallback (same results)
    use_kernel = _kernels.AVAILABLE

    @property
    def _kargs(self):
        if not self.use_kernel or not isinstance(self._fparams, _ArrayEpsParams):
            return None
        return self._kargs_cache

    def _compute_numpy(self, alpha_ref, omega_m, omega_l_hat, tau_cor=0.0, tau_g=0.0) -> np.ndarray:
        np.multiply(self._J, alpha_ref, out=self.inertia_Nm)
        motor_friction(omega_m, self._fparams, out=self.friction_motor_Nm, work=self._work)
        load_friction(omega_l_hat, self._fparams, out=self.friction_load_Nm, work=self._work)
        self.coriolis_Nm[...] = 0.0 if tau_cor is None else tau_cor
        self.gravity_Nm[...] = 0.0 if tau_g is None else tau_g
        tot = self.total_Nm
        np.add(self.inertia_Nm, self.friction_motor_Nm, out=tot)
        tot += self.friction_load_Nm
        tot += self.coriolis_Nm
        tot += self.gravity_Nm
        return tot


class _ArrayEpsParams:
    """View of MotorLegParams whose Coulomb eps is an (n,) array (allocation-free ufuncs)."""

    __slots__ = ("tau_cfm", "tau_cfl", "B_m", "B_l", "coulomb_eps_radps")

    def __init__(self, p: MotorLegParams):
        self.tau_cfm, self.tau_cfl, self.B_m, self.B_l = p.tau_cfm, p.tau_cfl, p.B_m, p.B_l
        self.coulomb_eps_radps = np.full(p.n, p.coulomb_eps_radps)
