"""MuJoCo backend: physics at the inner-loop rate, the firmware inner loop every physics step.

One :meth:`SimBackend.apply_action` = one outer-loop period ``dt_outer_s = 1 / outer_loop.rate_hz``
= ``n_sub`` physics steps of ``sim.timestep_s`` (1 ms / 0.2 ms = 5). Per physics step:
``tau_out = inner_loop.step(tau_ref)`` -> ``d.ctrl`` (motor actuators on span, swing and the
knee ROTOR) -> one MuJoCo step. The inner loop's rate must equal the physics rate.

Stepping is split ``mj_step2`` (actuation, constraint solve, integration) then ``mj_step1``
(positions, velocities, position/velocity sensors of the *new* state), so that after each
physics step ``qpos``, site positions, IMU attitude/gyro and COM all describe the same instant.
Acceleration-stage sensors (contact forces, accelerometer) are those of the step just taken,
i.e. the forces that acted over the last 0.2 ms. (Identical trajectory to ``mj_step``.)

Measurements (the only thing a controller sees, :class:`Observation`):

* ``q_motor``/``dq_motor``: motor-side encoders at the gearbox output. Hips: the joint; knee:
  the ROTOR (motor end of the wire), never the load. Angles get Gaussian noise
  ``sensors.encoder_noise_rad`` and are then quantised to ``2 pi / 2**sensors.encoder_bits``;
  velocities are the true rotor velocities plus ``sensors.velocity_noise_radps`` noise.
* ``current_A`` = the inner loop's measured current, ``tau_measured_Nm = K_I * current_A``.
* IMU from the ``imu`` site: ``framequat`` (w x y z), ``gyro`` (+ ``imu_noise_gyro_radps``),
  ``accelerometer``.
* ``foot_contact``: contact normal force (floor + press plate) > ``sensors.contact_threshold_N``.
* Every channel is delayed by ``sensors.latency_cycles`` outer-loop cycles (one ring buffer).

``sensor_noise=False`` switches off all Gaussian noise, including the inner loop's
current-sensor noise (quantisation stays: it is resolution, not noise).

Ground truth for logs only: :meth:`SimBackend.truth`. Per-physics-step signals of the last
outer period: :attr:`SimBackend.inner_buf` (``n_sub x sum(counts)``, columns in
:attr:`SimBackend.inner_fields` order).
"""
from __future__ import annotations

import dataclasses
import time
from math import isfinite, pi

import numpy as np

from ... import JOINT_NAMES, N_JOINTS, N_LEGS
from ...errors import ScitdogError, SimulationDiverged
from ..base import Action, Backend, Observation, register_backend
from .mjcf import SimSetup, build_mjcf, model_index, reflected_motor_inertia, stand_qpos, wire_damping

INNER_FIELDS: tuple[tuple[str, int], ...] = (
    ("t_s", 1),
    ("i_des_A", 12), ("i_meas_A", 12), ("i_out_A", 12), ("tau_filtered_Nm", 12), ("tau_out_Nm", 12),
    ("q_motor", 12), ("dq_motor", 12), ("q_load", 12), ("dq_load", 12), ("tau_wire_Nm", 4),
)
#: ground-truth signals of :meth:`SimBackend.truth` (name, element count), in order
TRUTH_FIELDS: tuple[tuple[str, int], ...] = (
    ("q_load", 12), ("dq_load", 12), ("tau_wire_Nm", 4), ("grf_N", 12), ("com_m", 3),
    ("trunk_pos_m", 3), ("trunk_quat_wxyz", 4), ("foot_pos_world_m", 12), ("contact", 4),
)
_INNER_ARRAYS = ("i_des_A", "i_meas_A", "i_out_A", "tau_filtered_Nm", "tau_out_Nm")
_DERIVED = ("q_motor", "dq_motor", "q_load", "dq_load", "tau_wire_Nm")

# measurement vector (the latency ring buffer's row layout)
_MEAS = (("q_motor", 12), ("dq_motor", 12), ("current_A", 12), ("tau_measured_Nm", 12),
         ("imu_quat", 4), ("imu_gyro", 3), ("imu_acc", 3), ("contact", 4))


_max_reduce = np.maximum.reduce
_sum_reduce = np.add.reduce

#: Optional per-tick instrumentation (``scitdog bench``): an object with an int64 array ``ns``
#: of shape (ticks, slots) and an int ``tick``; a backend built while this is set records the
#: firmware-model and physics time of each :meth:`SimBackend.apply_action` into it. ``None``
#: (the default) costs one attribute test per outer tick.
PROFILER = None
PROF_INNER, PROF_PHYSICS, PROF_BACKEND = 0, 1, 2


def _slices(fields) -> dict[str, slice]:
    out, k = {}, 0
    for name, n in fields:
        out[name] = slice(k, k + n)
        k += n
    return out


def raw_mj_step_rate(model, n_steps: int = 20000, qpos=None) -> float:
    """Physics steps per wall second of bare ``mj_step`` (one C call, ``nstep = n_steps``)."""
    import mujoco

    d = mujoco.MjData(model)
    if qpos is not None:
        d.qpos[:] = qpos
    mujoco.mj_forward(model, d)
    t0 = time.perf_counter()
    mujoco.mj_step(model, d, nstep=int(n_steps))
    return int(n_steps) / (time.perf_counter() - t0)


@register_backend("sim")
class SimBackend(Backend):
    """The robot in MuJoCo, driven through the same firmware inner loop as the hardware model."""

    inner_fields = INNER_FIELDS
    truth_fields = TRUTH_FIELDS

    def __init__(self, robot, setup: SimSetup = SimSetup(), seed: int = 0, sensor_noise: bool = True):
        import mujoco

        from ...control.inner_loop import InnerLoop, InnerLoopParams

        self._mj = mujoco
        self.robot, self.setup, self.seed, self.sensor_noise = robot, setup, int(seed), bool(sensor_noise)
        sim = robot.sim
        self.timestep_s = float(sim.timestep_s)
        self.dt_outer_s = 1.0 / float(robot.outer_loop.rate_hz)
        self.n_sub = int(round(self.dt_outer_s / self.timestep_s))
        if self.n_sub < 1 or abs(self.n_sub * self.timestep_s - self.dt_outer_s) > 1e-9:
            raise ScitdogError(f"outer-loop period {self.dt_outer_s} s is not a whole number of "
                               f"sim.timestep_s = {self.timestep_s} s")
        if abs(float(robot.inner_loop.rate_hz) * self.timestep_s - 1.0) > 1e-9:
            raise ScitdogError(f"inner_loop.rate_hz = {robot.inner_loop.rate_hz} must equal the physics "
                               f"rate 1/sim.timestep_s = {1.0 / self.timestep_s:g} Hz (one firmware tick "
                               "per physics step)")

        self._xml = build_mjcf(robot, setup)
        self.model = m = mujoco.MjModel.from_xml_string(self._xml)
        self.data = d = mujoco.MjData(m)
        self.ix = ix = model_index(m)
        if not np.array_equal(ix.actuator_id, np.arange(N_JOINTS)) or m.nu != N_JOINTS:
            raise ScitdogError("MuJoCo actuators are not in joint order (internal error)")
        self._qstand = stand_qpos(m, robot, setup)

        # RNG: one stream for the inner loop's current noise, one for the backend's sensors;
        # states saved so initialize() restarts both (same seed -> same run).
        ss = np.random.SeedSequence(self.seed)
        self._rng_il, self._rng = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(2))
        self._rng_states = (self._rng_il.bit_generator.state, self._rng.bit_generator.state)
        params = InnerLoopParams.from_robot(robot)
        if not self.sensor_noise and hasattr(params, "current_noise_A"):
            params = dataclasses.replace(params, current_noise_A=0.0)
        self.inner_loop = InnerLoop(params, n=N_JOINTS, rng=self._rng_il)

        # --- constants -------------------------------------------------------------------
        self.tau_max_Nm = float(robot.motor.max_torque_Nm)
        self.K_w = float(robot.wire.K_w)
        self.K_I = float(robot.motor.K_I_NmPerA)
        se = robot.sensors
        self._enc_res = 2.0 * pi / 2.0 ** int(se.encoder_bits)
        self._enc_inv = 1.0 / self._enc_res
        noise = self.sensor_noise
        self._sd_q = float(se.encoder_noise_rad) if noise else 0.0
        self._sd_dq = float(se.velocity_noise_radps) if noise else 0.0
        self._sd_gyro = float(se.imu_noise_gyro_radps) if noise else 0.0
        self._latency = int(se.latency_cycles)
        self._contact_N = float(se.contact_threshold_N)
        self._div_limit = float(sim.divergence_limit)

        # --- cached views into MjData (valid for the lifetime of d) ------------------------
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._sd = d.sensordata
        self._xfrc = d.xfrc_applied
        self._site_xpos = d.site_xpos
        self._dof_joint_name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(j))
                                for j in m.dof_jntid]
        self._warn_ids = np.array([int(getattr(mujoco.mjtWarning, w)) for w in
                                   ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC", "mjWARN_BADCTRL")])
        self._warn_number = d.warning.number            # live view of MuJoCo's warning counters
        self._warn_mask = np.zeros(self._warn_number.shape[0], dtype=self._warn_number.dtype)
        self._warn_mask[self._warn_ids] = 1

        def sadr(name):
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if i < 0:
                return None
            a = int(m.sensor_adr[i])
            return slice(a, a + int(m.sensor_dim[i]))

        self._s_grf = [sadr(f"{leg}_grf") for leg in ("FL", "FR", "RL", "RR")]
        self._grf_idx = (np.array([[s.start, s.start + 1, s.start + 2] for s in self._s_grf], dtype=np.intp)
                         if setup.floor else None)
        self._s_press = None if setup.press_leg is None else sadr(
            f"{('FL', 'FR', 'RL', 'RR')[setup.press_leg]}_press")
        self._s_com, self._s_quat = sadr("com"), sadr("imu_quat")
        self._s_gyro, self._s_acc = sadr("imu_gyro"), sadr("imu_acc")
        self._plate_mocap = (int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "press_plate")])
                             if setup.press_leg is not None else -1)

        # --- per-physics-step buffer -----------------------------------------------------
        self.inner_slices = _slices(INNER_FIELDS)
        ncol = sum(n for _, n in INNER_FIELDS)
        self.inner_buf = np.zeros((self.n_sub, ncol))
        sl = self.inner_slices
        self._il_arrays = tuple(getattr(self.inner_loop, f) for f in _INNER_ARRAYS)
        # the firmware model writes its n_sub ticks straight into the buffer's columns
        self._il_blocks = tuple(self.inner_buf[:, sl[f]] for f in _INNER_ARRAYS)
        self.inner_loop.bind_block(*self._il_blocks)
        self._tau_out_rows = tuple(self.inner_buf[k, sl["tau_out_Nm"]] for k in range(self.n_sub))
        self._raw = np.zeros((self.n_sub, m.nq + m.nv))       # qpos | qvel after each step
        self._raw_rows = tuple((self._raw[k, :m.nq], self._raw[k, m.nq:]) for k in range(self.n_sub))
        # per step k: destination views (5 inner-loop arrays, qpos, qvel), built once
        self._row_views = [tuple(self.inner_buf[k, sl[f]] for f in _INNER_ARRAYS)
                           + (self._raw[k, :m.nq], self._raw[k, m.nq:]) for k in range(self.n_sub)]
        self._tcol = self.inner_buf[:, 0]
        self._k1 = np.arange(1, self.n_sub + 1, dtype=float)
        # derived columns (q_motor, dq_motor, q_load, dq_load, tau_wire) = raw @ S, one matmul
        d0 = sl["q_motor"].start
        assert sl["tau_wire_Nm"].stop == ncol and all(
            sl[a].stop == sl[b].start for a, b in zip(_DERIVED[:-1], _DERIVED[1:]))
        S = np.zeros((m.nq + m.nv, ncol - d0))
        c = {f: sl[f].start - d0 for f in _DERIVED}
        knee = np.arange(2, N_JOINTS, 3)
        for j in range(N_JOINTS):
            S[ix.motor_qadr[j], c["q_motor"] + j] = 1.0
            S[m.nq + ix.motor_dadr[j], c["dq_motor"] + j] = 1.0
            S[ix.motor_qadr[j], c["q_load"] + j] = 1.0
            S[m.nq + ix.motor_dadr[j], c["dq_load"] + j] = 1.0
        for leg, j in enumerate(knee):
            S[ix.wire_qadr[leg], c["q_load"] + j] = 1.0
            S[m.nq + ix.wire_dadr[leg], c["dq_load"] + j] = 1.0
            S[ix.wire_qadr[leg], c["tau_wire_Nm"] + leg] = -self.K_w     # tau_wire = K_w (q_m - q_l)
        self._S = S
        self._derived_out = self.inner_buf[:, d0:]
        self._tau_out_block = self.inner_buf[:, sl["tau_out_Nm"]]
        last = self.inner_buf[self.n_sub - 1]
        self._last = {f: last[sl[f]] for f, _ in INNER_FIELDS}

        # --- measurement / observation ---------------------------------------------------
        self._ms = _slices(_MEAS)
        nmeas = sum(n for _, n in _MEAS)
        self._meas = np.zeros(nmeas)
        self._ring = np.zeros((self._latency + 1, nmeas))
        self._ring_w = 0
        self._obs_flat = np.zeros(nmeas)
        o, ms = self._obs_flat, self._ms
        self._obs = Observation(q_motor=o[ms["q_motor"]], dq_motor=o[ms["dq_motor"]],
                                current_A=o[ms["current_A"]], tau_measured_Nm=o[ms["tau_measured_Nm"]],
                                imu_quat=o[ms["imu_quat"]], imu_gyro=o[ms["imu_gyro"]],
                                imu_acc=o[ms["imu_acc"]])
        self._obs_contact = o[ms["contact"]]
        self._mv = {f: self._meas[ms[f]] for f, _ in _MEAS}
        self._noise12 = np.zeros(N_JOINTS)
        self._noise3 = np.zeros(3)
        self._absv = np.zeros(m.nv)
        self._warn_ids_t = tuple(int(i) for i in self._warn_ids)
        self._dsbl_sensor = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self._noisy_sensors = self._sd_q > 0.0 or self._sd_dq > 0.0
        qm = sl["q_motor"]
        assert sl["dq_motor"].start == qm.stop and self._ms["dq_motor"].start == self._ms["q_motor"].stop
        self._last_qdq = self.inner_buf[self.n_sub - 1, qm.start:qm.start + 2 * N_JOINTS]
        self._meas_qdq = self._meas[self._ms["q_motor"].start:self._ms["dq_motor"].stop]
        sq, sg, sa = self._s_quat, self._s_gyro, self._s_acc
        ok = (sq is not None and sg is not None and sa is not None and sq.stop == sg.start and sg.stop == sa.start
              and self._ms["imu_gyro"].start == self._ms["imu_quat"].stop
              and self._ms["imu_acc"].start == self._ms["imu_gyro"].stop)
        self._imu_src = self._sd[sq.start:sa.stop] if ok else None
        self._imu_dst = self._meas[self._ms["imu_quat"].start:self._ms["imu_acc"].stop]
        self._sd_press = self._sd[self._s_press] if self._s_press is not None else None

        self._applied = Action(tau_ref_Nm=np.zeros(N_JOINTS))
        self._fext = np.zeros(3)
        self._fext_on = False
        self._fext_com = True
        self._r = np.zeros(3)

        # ground truth: every float signal is a view into one flat vector (TRUTH_FIELDS order,
        # the contact flags as 0/1), so a logger can copy a whole sample at once
        self.truth_slices = _slices(TRUTH_FIELDS)
        self.truth_vector = np.zeros(sum(n for _, n in TRUTH_FIELDS))
        tv, ts = self.truth_vector, self.truth_slices
        shapes = {"grf_N": (N_LEGS, 3), "foot_pos_world_m": (N_LEGS, 3)}
        self._truth = {f: tv[ts[f]].reshape(shapes.get(f, (n,))) for f, n in TRUTH_FIELDS if f != "contact"}
        self._truth["contact"] = np.zeros(N_LEGS, dtype=bool)
        self._truth_contact_f = tv[ts["contact"]]
        d0 = sl["q_load"].start
        assert sl["dq_load"].start == d0 + 12 and sl["tau_wire_Nm"].start == d0 + 24
        self._last_load = self.inner_buf[self.n_sub - 1, d0:d0 + 28]     # q_load | dq_load | tau_wire
        self._truth_load = tv[ts["q_load"].start:ts["tau_wire_Nm"].stop]
        self._grf = self._truth["grf_N"]          # _measure writes the contact forces here
        self._grf_z = self._grf[:, 2]
        self._steps = 0
        self._warn_count = 0
        self._initialized = False
        self.profiler = PROFILER

    # ------------------------------------------------------------------ properties / extras
    @property
    def mjcf_xml(self) -> str:
        """The generated MJCF (attach it to logs: it fully describes the simulated robot)."""
        return self._xml

    def contact_params(self) -> dict:
        """Contact and solver settings (for log metadata: report them with every result)."""
        s = self.robot.sim
        m = self.model
        return {
            "timestep_s": self.timestep_s, "integrator": str(s.integrator), "solver": str(s.solver),
            "contact_solref": [float(v) for v in s.contact_solref],
            "contact_solimp": [float(v) for v in s.contact_solimp],
            "friction": float(s.friction),
            "condim": int(m.geom_condim[self._mj.mj_name2id(m, self._mj.mjtObj.mjOBJ_GEOM, "FL_foot")]),
            "cone": "elliptic" if m.opt.cone == self._mj.mjtCone.mjCONE_ELLIPTIC else "pyramidal",
            "impratio": float(m.opt.impratio),
            "foot_radius_m": float(self.robot.leg.foot_radius_m),
            "foot_parallel_solref": [float(v) for v in s.foot_parallel_solref],
            "K_w_Nm_per_rad": self.K_w, "wire_damping_Nms_per_rad": wire_damping(self.robot),
            "J_m_kgm2": reflected_motor_inertia(self.robot),
            "base": self.setup.base, "base_height_m": self.setup.height(self.robot),
            "lock_load_joints": self.setup.lock_load_joints, "press_leg": self.setup.press_leg,
            "floor": self.setup.floor, "gravity_mps2": float(-m.opt.gravity[2]),
        }

    def set_external_force(self, force_world_N, through_com: bool = True) -> None:
        """Constant external force on the trunk (world frame, N) until changed; zero to remove.

        ``through_com``: add the moment ``(com - xipos) x f`` (recomputed every outer cycle) so
        the force acts through the whole robot's COM and does not pitch it.
        """
        self._fext[:] = force_world_N
        self._fext_com = bool(through_com)
        self._fext_on = bool(np.any(self._fext != 0.0))
        if not self._fext_on:
            self._xfrc[self.ix.trunk_body, :] = 0.0
        else:
            self._update_fext()

    def _update_fext(self) -> None:
        b = self.ix.trunk_body
        f, r, x = self._fext, self._r, self._xfrc[b]
        x[:3] = f
        if self._fext_com:
            np.subtract(self.data.subtree_com[b], self.data.xipos[b], out=r)
            x[3] = r[1] * f[2] - r[2] * f[1]
            x[4] = r[2] * f[0] - r[0] * f[2]
            x[5] = r[0] * f[1] - r[1] * f[0]
        else:
            x[3:] = 0.0

    def set_mocap_z(self, z_m: float) -> None:
        """Height of the press plate's top surface (world z, m). Needs ``SimSetup(press_leg=...)``."""
        if self._plate_mocap < 0:
            raise ScitdogError("set_mocap_z needs a press plate: SimSetup(press_leg=0..3)")
        self.data.mocap_pos[self._plate_mocap, 2] = float(z_m)

    # ------------------------------------------------------------------ Backend interface
    def initialize(self) -> Observation:
        """Reset to the stand pose (wire pre-twisted for the weight; see ``stand_qpos``).

        No settling is done here: the inner loop starts from zero current, and the controller's
        first cycles take the load (the sag over the ~3 ms current rise is ~0.1 mm).
        """
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        d.qpos[:] = self._qstand
        mj.mj_forward(m, d)
        self._rng_il.bit_generator.state = self._rng_states[0]
        self._rng.bit_generator.state = self._rng_states[1]
        self.inner_loop.reset()
        self._fext[:] = 0.0
        self._fext_on = False
        self._steps = 0
        self._warn_count = self._warnings()
        self._applied.tau_ref_Nm[:] = 0.0
        for k in range(self.n_sub):                      # fill the buffer with the start state
            for dst, src in zip(self._row_views[k], self._il_arrays + (d.qpos, d.qvel)):
                dst[:] = src
        self._tcol[:] = d.time
        np.matmul(self._raw, self._S, out=self._derived_out)
        self._measure()
        self._ring[:] = self._meas
        self._ring_w = 0
        self._publish()
        self._initialized = True
        return self._obs

    def apply_action(self, action: Action) -> Action:
        """Clamp ``tau_ref`` to +-max torque, then run ``n_sub`` (inner loop + physics) steps.

        Returns the applied action (a preallocated object, overwritten next call).
        Raises :class:`SimulationDiverged` on NaN / runaway velocities / MuJoCo instability.
        """
        if not self._initialized:
            self.initialize()
        prof = self.profiler
        if prof is not None:
            t0 = time.perf_counter_ns()
        m, d = self.model, self.data
        tau_ref = self._applied.tau_ref_Nm
        np.minimum(action.tau_ref_Nm, self.tau_max_Nm, out=tau_ref)      # = np.clip, without
        np.maximum(tau_ref, -self.tau_max_Nm, out=tau_ref)               # its wrapper's cost
        if self._fext_on:
            self._update_fext()
        # The firmware model has no plant feedback (its "measured current" is its own filter
        # output): its n_sub ticks at this tau_ref are computed first, into inner_buf, and
        # each physics step then applies its tick's torque.
        self.inner_loop.step_block(tau_ref)
        if prof is not None:
            t1 = time.perf_counter_ns()
        step1, step2 = self._mj.mj_step1, self._mj.mj_step2
        qpos, qvel, ctrl = self._qpos, self._qvel, self._ctrl
        copyto = np.copyto
        # Sensors are outputs only (nothing in the dynamics reads them) and are read once per
        # outer period: they are computed in the last physics step of the period only.
        opt = m.opt
        flags = opt.disableflags
        opt.disableflags = flags | self._dsbl_sensor
        try:
            last = self.n_sub - 1
            for k, (tau_k, (rq, rv)) in enumerate(zip(self._tau_out_rows, self._raw_rows)):
                if k == last:
                    opt.disableflags = flags
                copyto(ctrl, tau_k)
                step2(m, d)
                step1(m, d)
                copyto(rq, qpos)
                copyto(rv, qvel)
        finally:
            opt.disableflags = flags
        if prof is not None:
            t2 = time.perf_counter_ns()
        np.multiply(self._k1, self.timestep_s, out=self._tcol)
        self._tcol += self._steps * self.timestep_s
        self._steps += self.n_sub
        np.matmul(self._raw, self._S, out=self._derived_out)
        self._check_divergence()
        self._measure()
        self._publish()
        if prof is not None:
            row = prof.ns[prof.tick]
            row[PROF_INNER] = t1 - t0
            row[PROF_PHYSICS] = t2 - t1
            row[PROF_BACKEND] = time.perf_counter_ns() - t2
        return self._applied

    def get_latest_observation(self) -> Observation:
        return self._obs

    def shutdown(self) -> None:
        """Nothing to stop in simulation; zero the controls (idempotent)."""
        if getattr(self, "data", None) is not None:
            self._ctrl[:] = 0.0

    def truth(self) -> dict[str, np.ndarray]:
        """Ground truth after the last outer cycle (preallocated arrays, overwritten in place).

        The float arrays are views into :attr:`truth_vector` (layout :data:`TRUTH_FIELDS`, with
        ``contact`` as 0/1); ``truth()["contact"]`` is a bool array.
        """
        t, d = self._truth, self.data
        np.copyto(self._truth_load, self._last_load)       # q_load, dq_load, tau_wire: one copy
        # grf_N is written by _measure
        np.copyto(t["com_m"], self._sd[self._s_com])
        b = self.ix.trunk_body
        np.copyto(t["trunk_pos_m"], d.xpos[b])
        np.copyto(t["trunk_quat_wxyz"], d.xquat[b])
        np.take(self._site_xpos, self.ix.foot_site, axis=0, out=t["foot_pos_world_m"])
        np.greater(self._grf[:, 2], self._contact_N, out=t["contact"])
        np.copyto(self._truth_contact_f, t["contact"])
        return t

    # ------------------------------------------------------------------ internals
    def _warnings(self) -> int:
        return int(self._warn_number[self._warn_ids].sum())

    def _check_divergence(self) -> None:
        """Cheap test every outer cycle; the diagnosis only runs when something is wrong."""
        np.abs(self._qvel, out=self._absv)
        vmax = _max_reduce(self._absv)
        wn = self._warn_number
        if (vmax <= self._div_limit and isfinite(_sum_reduce(self._tau_out_block, None))
                and isfinite(_sum_reduce(self._qpos)) and sum(int(wn[i]) for i in self._warn_ids_t) == self._warn_count):
            return
        t = self._steps * self.timestep_s
        pre = f"simulation diverged at t = {t:.4f} s: "
        bad = ~np.isfinite(self._tau_out_block).all(axis=0)
        if bad.any():
            names = ", ".join(JOINT_NAMES[i] for i in np.nonzero(bad)[0])
            raise SimulationDiverged(pre + f"NaN/Inf motor torque on {names} (check the controller's tau_ref)")
        if not (np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all()):
            badv = np.nonzero(~np.isfinite(self._qvel))[0]
            which = self._dof_joint_name[int(badv[0])] if badv.size else "qpos"
            raise SimulationDiverged(pre + f"NaN/Inf state at {which}")
        i = int(np.argmax(self._absv))
        if self._absv[i] > self._div_limit:
            raise SimulationDiverged(pre + f"|qvel| = {self._absv[i]:.3g} at {self._dof_joint_name[i]} "
                                     f"exceeds sim.divergence_limit = {self._div_limit:g}")
        names = [nm for nm, i in zip(("bad qpos", "bad qvel", "bad qacc", "bad ctrl"), self._warn_ids)
                 if int(self._warn_number[i]) > 0]
        self._warn_count = self._warnings()
        raise SimulationDiverged(pre + f"MuJoCo reported {', '.join(names)} (MuJoCo resets the state "
                                 "when this happens)")

    def _measure(self) -> None:
        """Fill the measurement vector from the state after the last physics step."""
        if self._noisy_sensors:
            self._measure_noisy()
        else:
            np.copyto(self._meas_qdq, self._last_qdq)     # q_motor | dq_motor, one copy
        q = self._mv["q_motor"]
        q *= self._enc_inv
        np.rint(q, out=q)
        q *= self._enc_res
        il = self.inner_loop
        np.copyto(self._mv["current_A"], il.i_meas_A)
        np.multiply(il.i_meas_A, self.K_I, out=self._mv["tau_measured_Nm"])
        if self._imu_src is not None:
            np.copyto(self._imu_dst, self._imu_src)       # quat | gyro | acc, one copy
            if self._sd_gyro > 0.0:
                g = self._mv["imu_gyro"]
                self._rng.standard_normal(out=self._noise3)
                self._noise3 *= self._sd_gyro
                g += self._noise3
        else:
            self._measure_imu()
        grf = self._grf
        if self._grf_idx is not None:
            np.take(self._sd, self._grf_idx, out=grf)
        else:
            grf[:] = 0.0
        if self._s_press is not None:
            grf[self.setup.press_leg] += self._sd_press
        np.greater(self._grf_z, self._contact_N, out=self._mv["contact"])   # bool -> 0/1 float

    def _measure_noisy(self) -> None:
        """Encoder angles and velocities with Gaussian noise (q before quantisation)."""
        mv, last = self._mv, self._last
        q, dq = mv["q_motor"], mv["dq_motor"]
        if self._sd_q > 0.0:
            self._rng.standard_normal(out=self._noise12)
            self._noise12 *= self._sd_q
            np.add(last["q_motor"], self._noise12, out=q)
        else:
            q[:] = last["q_motor"]
        if self._sd_dq > 0.0:
            # drawn after the angle noise, as before quantisation was split out (same stream order)
            self._rng.standard_normal(out=self._noise12)
            self._noise12 *= self._sd_dq
            np.add(last["dq_motor"], self._noise12, out=dq)
        else:
            dq[:] = last["dq_motor"]

    def _measure_imu(self) -> None:
        mv, sd = self._mv, self._sd
        mv["imu_quat"][:] = sd[self._s_quat]
        g = mv["imu_gyro"]
        g[:] = sd[self._s_gyro]
        if self._sd_gyro > 0.0:
            self._rng.standard_normal(out=self._noise3)
            self._noise3 *= self._sd_gyro
            g += self._noise3
        mv["imu_acc"][:] = sd[self._s_acc]

    def _publish(self) -> None:
        """Push the measurement through the latency ring buffer into the Observation."""
        L = self._latency
        if L == 0:
            np.copyto(self._obs_flat, self._meas)
        else:
            self._ring_w = (self._ring_w + 1) % (L + 1)
            self._ring[self._ring_w] = self._meas
            self._obs_flat[:] = self._ring[(self._ring_w - L) % (L + 1)]
        np.greater(self._obs_contact, 0.5, out=self._obs.foot_contact)
        self._obs.t_s = max(0.0, self._steps * self.timestep_s - L * self.dt_outer_s)
