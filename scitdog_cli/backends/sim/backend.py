"""MuJoCo backend: the robot as the controller meets it (firmware, motor electrics, sensors).

One :meth:`SimBackend.apply_action` = one outer-loop period ``dt_outer_s = 1 / outer_loop.rate_hz``
= ``n_sub`` firmware ticks of ``1 / inner_loop.rate_hz`` (1 ms / 0.2 ms = 5), each of
``n_phys`` physics steps of ``sim.timestep_s`` (any integer: 1 at 0.2 ms, 2 at 0.1 ms). Per
firmware tick: the encoders are sampled, the firmware (:class:`~scitdog_cli.control.inner_loop.InnerLoop`)
samples the winding current and sets a new voltage; per physics step: the winding current is
advanced with that voltage held and the back-EMF of the rotor speed of the step
(``motor.electrics: rl``), its torque goes to ``d.ctrl`` (span, swing and knee MOTORS; the knee
motor acts on ``theta_knee = rotor + c swing``, :mod:`scitdog_cli.model.transmission`), then
one MuJoCo step.

Joint space vs motor space: the controller's :class:`Action` and :class:`Observation` are in
joint space (``q_motor`` of the knee = the motor end of the wire as a knee angle). The backend
maps the torque reference to motor torques (``T^-T``), limits each motor at
``motor.max_torque_Nm``, and maps the encoder angles back (``T^-1``) with the same
:class:`~scitdog_cli.model.transmission.KneeDrive` as the controller and the CAN joint map.
``/inner`` holds motor-space values (``q_motor``, ``dq_motor``: the true motor angles and
speeds; ``tau_out_Nm``: the motor torques).

With numba, a period is ONE compiled call (:func:`scitdog_cli.backends.sim.tick.period`: the
firmware ticks, MuJoCo's steps through its C API (:mod:`scitdog_cli.backends.sim.capi`), the
sensor-stage switching and the period's end), bit-identical to the per-call path it replaces
(``SimBackend.compiled_period = False``, and the fallback when MuJoCo's library or the
``mjOption`` layout cannot be checked). A MuJoCo *fatal* error inside that call is not turned
into ``mujoco.FatalError`` (the bindings' interception is bypassed: MuJoCo's own handler ends the
process); warnings are printed and counted (``d.warning``) as through the bindings.

Stepping is split ``mj_step2`` (actuation, constraint solve, integration) then ``mj_step1``
(positions, velocities, position/velocity sensors of the *new* state), so that after each
physics step ``qpos``, site positions, IMU attitude/gyro and COM all describe the same instant.
Acceleration-stage sensors (contact forces, accelerometer) are those of the step just taken.

Measurements (the only thing a controller sees, :class:`Observation`), ``sensors.mode: robot``:

* encoders: at every firmware tick the motor angle plus ``sensors.encoder_noise_rad`` noise,
  quantised to ``2 pi / (encoder_counts_per_rev x gear_ratio)`` at the output;
* velocity as the firmware reports it: the difference of successive encoder samples over the
  tick, through a first-order low-pass at ``sensors.velocity_filter_hz`` (+ optional white noise);
* ``current_A`` = the firmware's measured current of its last tick, ``tau_measured_Nm`` =
  ``T^T (K_I current_A)``;
* IMU from the ``imu`` site, sampled at ``sensors.imu_rate_hz`` and held: attitude with a tilt
  bias (drawn per seed) and noise, gyro with bias and noise, accelerometer with noise;
* every channel delayed by ``sensors.latency_cycles`` outer cycles (one ring buffer);
* ``foot_contact``: the torque-based estimator (:class:`~scitdog_cli.control.contact.TorqueContactEstimator`,
  the CAN backend's) on the delayed measurements; ``sensors.contact: ideal`` gives the delayed
  true switch (contact normal force > ``sensors.contact_threshold_N``) instead.

``sensors.mode: ideal`` (ablation): exact motor angles and velocities at the end of the period,
exact IMU, no latency, no current noise. ``sensor_noise=False`` (tests) switches off every
random term (noise and biases) and keeps quantisation, filtering and latency.

Ground truth for logs only: :meth:`SimBackend.truth`. Per-firmware-tick signals of the last
outer period: :attr:`SimBackend.inner_buf` (``n_sub x sum(counts)``, columns in
:attr:`SimBackend.inner_fields` order; each row is the state at the end of its tick).
"""
from __future__ import annotations

import dataclasses
import itertools
import time
from math import cos, exp, isfinite, pi, sin, sqrt

import numpy as np

from ... import JOINT_NAMES, N_JOINTS, N_LEGS
from ...control.contact import TorqueContactEstimator
from ...control.inner_loop import InnerLoop, InnerLoopParams
from ...errors import ScitdogError, SimulationDiverged
from ...model.transmission import KneeDrive
from ..base import Action, Backend, Observation, register_backend
from . import capi
from . import tick as _tk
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

#: Slots of the optional per-tick instrumentation (``scitdog bench``): a backend given a
#: ``profiler`` (an object with an int64 array ``ns`` of shape (ticks, slots) and an int
#: ``tick``) records the firmware-model and physics time of each :meth:`SimBackend.apply_action`
#: into it; ``None`` (the default) costs one attribute test per outer tick.
PROF_INNER, PROF_PHYSICS, PROF_BACKEND = 0, 1, 2


def _slices(fields) -> dict[str, slice]:
    out, k = {}, 0
    for name, n in fields:
        out[name] = slice(k, k + n)
        k += n
    return out


def _qmul(a, b):
    """Hamilton product of two quaternions (w, x, y, z) given as float tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _small_rotation(rx: float, ry: float):
    """Unit quaternion of the rotation vector (rx, ry, 0) (body frame)."""
    th = sqrt(rx * rx + ry * ry)
    if th == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = sin(0.5 * th) / th
    return (cos(0.5 * th), rx * s, ry * s, 0.0)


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


def _profile_row(prof, t0_ns: int, t_fw_ns: int, t2_ns: int) -> None:
    """``scitdog bench``'s split of this tick's backend time: firmware, physics, the rest."""
    row = prof.ns[prof.tick]
    row[PROF_INNER] = t_fw_ns
    row[PROF_PHYSICS] = t2_ns - t0_ns - t_fw_ns
    row[PROF_BACKEND] = time.perf_counter_ns() - t2_ns


@register_backend("sim")
class SimBackend(Backend):
    """The robot in MuJoCo, driven through the same firmware inner loop as the hardware model."""

    inner_fields = INNER_FIELDS
    truth_fields = TRUTH_FIELDS

    def __init__(self, robot, setup: SimSetup = SimSetup(), seed: int = 0, sensor_noise: bool = True,
                 profiler=None):
        import mujoco

        self._mj = mujoco
        self.robot, self.setup, self.seed, self.sensor_noise = robot, setup, int(seed), bool(sensor_noise)
        sim = robot.sim
        self.timestep_s = float(sim.timestep_s)
        self.dt_outer_s = 1.0 / float(robot.outer_loop.rate_hz)
        self.dt_fw_s = 1.0 / float(robot.inner_loop.rate_hz)
        self.n_sub = int(round(self.dt_outer_s / self.dt_fw_s))          # firmware ticks per outer period
        self.n_phys = int(round(self.dt_fw_s / self.timestep_s))         # physics steps per firmware tick
        if self.n_sub < 1 or abs(self.n_sub * self.dt_fw_s - self.dt_outer_s) > 1e-12:
            raise ScitdogError(f"outer-loop period {self.dt_outer_s} s is not a whole number of firmware "
                               f"periods 1/inner_loop.rate_hz = {self.dt_fw_s} s")
        if self.n_phys < 1 or abs(self.n_phys * self.timestep_s - self.dt_fw_s) > 1e-12:
            raise ScitdogError(f"sim.timestep_s = {self.timestep_s:g} s must divide the firmware period "
                               f"1/inner_loop.rate_hz = {self.dt_fw_s:g} s a whole number of times")
        self.drive = KneeDrive.from_robot(robot)

        self._xml = build_mjcf(robot, setup)
        self.model = m = mujoco.MjModel.from_xml_string(self._xml)
        self.data = d = mujoco.MjData(m)
        self.ix = ix = model_index(m)
        if not np.array_equal(ix.actuator_id, np.arange(N_JOINTS)) or m.nu != N_JOINTS:
            raise ScitdogError("MuJoCo actuators are not in joint order (internal error)")
        self._qstand = stand_qpos(m, robot, setup)

        se = robot.sensors
        self.ideal_sensors = str(getattr(se, "mode", "robot")) == "ideal"
        self.ideal_contact = str(getattr(se, "contact", "ideal")) == "ideal"
        noise = self.sensor_noise and not self.ideal_sensors

        # RNG: one stream for the inner loop's current noise, one for the backend's sensors;
        # states saved so initialize() restarts both (same seed -> same run).
        ss = np.random.SeedSequence(self.seed)
        self._rng_il, self._rng = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(2))
        self._rng_states = (self._rng_il.bit_generator.state, self._rng.bit_generator.state)
        params = InnerLoopParams.from_robot(robot)
        if not noise:
            params = dataclasses.replace(params, current_noise_A=0.0)
        self.inner_loop = InnerLoop(params, n=N_JOINTS, rng=self._rng_il, physics_dt_s=self.timestep_s)
        self._sigma_i = params.current_noise_A

        # --- constants -------------------------------------------------------------------
        self.tau_max_Nm = float(robot.motor.max_torque_Nm)
        self.K_w = float(robot.wire.K_w)
        self.K_I = float(robot.motor.K_I_NmPerA)
        cpr = int(getattr(se, "encoder_counts_per_rev", 0))
        self._enc_res = 2.0 * pi / (cpr * float(robot.motor.gear_ratio)) if cpr > 0 else 0.0
        self._enc_inv = 1.0 / self._enc_res if cpr > 0 else 0.0
        self._sd_q = float(se.encoder_noise_rad) if noise else 0.0
        self._sd_dq = float(se.velocity_noise_radps) if noise else 0.0
        self._sd_gyro = float(se.imu_noise_gyro_radps) if noise else 0.0
        self._sd_gyro_b = float(getattr(se, "imu_gyro_bias_radps", 0.0)) if noise else 0.0
        self._sd_tilt = float(getattr(se, "imu_tilt_noise_rad", 0.0)) if noise else 0.0
        self._sd_tilt_b = float(getattr(se, "imu_tilt_bias_rad", 0.0)) if noise else 0.0
        self._sd_acc = float(getattr(se, "imu_noise_acc_mps2", 0.0)) if noise else 0.0
        self._imu_period = 0.0 if self.ideal_sensors else 1.0 / float(getattr(se, "imu_rate_hz", 1e9))
        self._inv_dt_fw = 1.0 / self.dt_fw_s
        self._vel_a = 1.0 - exp(-2.0 * pi * float(getattr(se, "velocity_filter_hz", 500.0)) * self.dt_fw_s)
        self._latency = 0 if self.ideal_sensors else int(se.latency_cycles)
        self._contact_N = float(se.contact_threshold_N)
        self._div_limit = float(sim.divergence_limit)
        self._g = float(-m.opt.gravity[2])
        self.contact_estimator = TorqueContactEstimator(robot)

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

        # --- motor coordinates: the motor hinges themselves (the knee rotor's angle is the knee
        # motor's, relative to its stator: the span link with the motor on the hip)
        self._Sq = np.zeros((N_JOINTS, m.nq))
        self._Sv = np.zeros((N_JOINTS, m.nv))
        self._Sq[np.arange(N_JOINTS), ix.motor_qadr] = 1.0
        self._Sv[np.arange(N_JOINTS), ix.motor_dadr] = 1.0
        if ix.knee_coupling != self.drive.c:
            raise ScitdogError("MuJoCo model and robot.leg.knee_drive disagree (internal error)")
        # encoder, drive and winding state as rows of one array (rows: scitdog_cli.backends.sim.tick.EN_*)
        self._en = np.zeros((_tk.EN_ROWS, N_JOINTS))
        self._omega = self._en[_tk.EN_OMEGA]        # motor speeds of the physics step
        self._theta = self._en[_tk.EN_THETA]        # encoder sample (quantised), motor space
        self._theta_prev = self._en[_tk.EN_PREV]
        self._vel_f = self._en[_tk.EN_VELF]         # firmware velocity (filtered difference)
        self._vtmp = np.zeros(N_JOINTS)
        self._tau_m = self._en[_tk.EN_TAUM]         # motor torque references
        self._cur_noise = np.zeros((self.n_sub, N_JOINTS))
        self._enc_noise = np.zeros((self.n_sub, N_JOINTS))

        # --- per-firmware-tick buffer -------------------------------------------------------
        self.inner_slices = _slices(INNER_FIELDS)
        ncol = sum(n for _, n in INNER_FIELDS)
        self.inner_buf = np.zeros((self.n_sub, ncol))
        sl = self.inner_slices
        il = self.inner_loop
        self._il_arrays = tuple(getattr(il, f) for f in _INNER_ARRAYS)
        self._il_rows = tuple(tuple(self.inner_buf[k, sl[f]] for f in _INNER_ARRAYS) for k in range(self.n_sub))
        self._raw = np.zeros((self.n_sub, m.nq + m.nv))       # qpos | qvel at the end of each tick
        self._raw_rows = tuple((self._raw[k, :m.nq], self._raw[k, m.nq:]) for k in range(self.n_sub))
        self._tcol = self.inner_buf[:, 0]
        self._k1 = np.arange(1, self.n_sub + 1, dtype=float) * self.dt_fw_s
        # derived columns (q_motor, dq_motor, q_load, dq_load, tau_wire) = raw @ S, one matmul
        d0 = sl["q_motor"].start
        assert sl["tau_wire_Nm"].stop == ncol and all(
            sl[a].stop == sl[b].start for a, b in itertools.pairwise(_DERIVED))
        S = np.zeros((m.nq + m.nv, ncol - d0))
        cc = {f: sl[f].start - d0 for f in _DERIVED}
        knee = np.arange(2, N_JOINTS, 3)
        S[:m.nq, cc["q_motor"]:cc["q_motor"] + N_JOINTS] = self._Sq.T
        S[m.nq:, cc["dq_motor"]:cc["dq_motor"] + N_JOINTS] = self._Sv.T
        S[ix.load_qadr, cc["q_load"] + np.arange(N_JOINTS)] = 1.0
        S[m.nq + ix.load_dadr, cc["dq_load"] + np.arange(N_JOINTS)] = 1.0
        c = self.drive.c
        for leg, j in enumerate(knee):
            # tau_wire = K_w (motor end of the wire - knee) = K_w (rotor - c swing - knee)
            S[ix.motor_qadr[j], cc["tau_wire_Nm"] + leg] = self.K_w
            S[ix.motor_qadr[j - 1], cc["tau_wire_Nm"] + leg] = -c * self.K_w
            S[ix.knee_qadr[leg], cc["tau_wire_Nm"] + leg] = -self.K_w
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
        self._imu_true = np.zeros(10)          # quat | gyro | acc from the simulator
        self._imu_held = np.zeros(10)          # the IMU's last sample (with its errors)
        self._imu_held[0] = 1.0
        self._imu_next_t = 0.0
        self._gyro_bias = np.zeros(3)
        self._tilt_bias = (1.0, 0.0, 0.0, 0.0)
        self._noise12 = np.zeros(N_JOINTS)
        self._noise3 = np.zeros(3)
        self._g_body = np.zeros(3)
        self._absv = np.zeros(m.nv)
        self._warn_ids_t = tuple(int(i) for i in self._warn_ids)
        self._dsbl_sensor = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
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
        self._epoch = 0
        self._truth_at: tuple[int, int] | None = None
        self.profiler = profiler
        self._fz = self._fused_setup() if _tk.AVAILABLE else None
        self._cp = self._compiled_setup() if self._fz is not None else None

    #: run each outer period through the fused kernels of :mod:`scitdog_cli.backends.sim.tick` (one call
    #: per firmware tick and physics step between the MuJoCo calls, one for the period's end:
    #: rows, divergence test, sensors, latency, contact) when available; the numpy code below
    #: is the reference and the fallback (same results to rounding, tests/control/test_kernels.py)
    use_fused = _tk.AVAILABLE

    #: the fused period's MuJoCo calls merged (``mj_step2``, then ``mj_step`` per firmware tick,
    #: then ``mj_step1``: the same work as ``mj_step2`` + ``mj_step1`` per step, in fewer calls;
    #: bit-identical, tests/control/test_kernels.py)
    merged_steps = True

    #: the fused period as ONE compiled call (:func:`scitdog_cli.backends.sim.tick.period`: the
    #: firmware ticks, MuJoCo's steps through its C API, the sensor-stage switching and the
    #: period's end) when :meth:`_compiled_setup` succeeded; bit-identical to the per-call path
    #: (tests/backends/sim/test_compiled_period.py). Profiled (``scitdog bench``), the firmware ticks are
    #: inside the one call, so the profile's ``physics`` holds them and ``inner_loop`` is 0.
    compiled_period = True

    @property
    def compiled_period_active(self) -> bool:
        """Whether :meth:`apply_action` runs each period as the one compiled call."""
        return bool(self.use_fused and self._fz is not None and self.compiled_period and self._cp is not None)

    def _compiled_setup(self) -> dict | None:
        """What :func:`~scitdog_cli.backends.sim.tick.period` needs (:mod:`.capi`): the step
        functions' and the structs' addresses, and ``disableflags`` as a checked view; None
        (the per-call path) if MuJoCo's library or the header's layout of ``mjOption`` cannot
        be used."""
        fns = capi.step_functions()
        view = capi.disableflags_view(self.model)
        if fns is None or view is None:
            return None
        C = np.zeros(_tk.C_SIZE, dtype=np.int64)
        C[_tk.C_STEP], C[_tk.C_STEP1], C[_tk.C_STEP2] = fns
        C[_tk.C_MODEL], C[_tk.C_DATA] = capi.struct_address(self.model), capi.struct_address(self.data)
        return {"C": C, "dflags": view}

    def _fused_setup(self) -> dict:
        F = _tk
        il = self.inner_loop
        p = il.params
        B = np.zeros(F.B_SIZE)
        B[F.B_INV_KI], B[F.B_IMAX], B[F.B_DT] = 1.0 / p.K_I_NmPerA, p.i_max_A, il.dt_s
        B[F.B_KP], B[F.B_KI], B[F.B_A], B[F.B_KI_NM] = p.kp, p.ki, p.filter_alpha, p.K_I_NmPerA
        B[F.B_YMAX] = il.V_max_V / il.R_ohm if il.rl else p.i_max_A
        B[F.B_R], B[F.B_SIGMA_I], B[F.B_SD_Q] = il.R_ohm, self._sigma_i, self._sd_q
        B[F.B_ENC_RES], B[F.B_ENC_INV], B[F.B_INV_DT], B[F.B_VEL_A] = (self._enc_res, self._enc_inv,
                                                                        self._inv_dt_fw, self._vel_a)
        if il.rl:
            el = il.elec
            assert el is not None
            B[F.B_E], B[F.B_F], B[F.B_INV_R], B[F.B_KE] = el.E, el.F, el.inv_R, el.K
            # the winding's current arrays become rows of the backend's state (same values, in place)
            for row, name in ((F.EN_ELI, "i_A"), (F.EN_ELIM, "i_mean_A")):
                self._en[row] = getattr(el, name)
                setattr(el, name, self._en[row])
        B[F.B_RL] = float(il.rl)
        B[F.B_ROBOT_SENSORS] = float(not self.ideal_sensors)
        B[F.B_COUPLED] = float(self.drive.coupled)
        B[F.B_SD_DQ], B[F.B_SD_TILT], B[F.B_SD_GYRO], B[F.B_SD_ACC] = (self._sd_dq, self._sd_tilt, self._sd_gyro,
                                                                        self._sd_acc)
        B[F.B_DIV_LIMIT], B[F.B_CONTACT_N], B[F.B_G] = self._div_limit, self._contact_N, self._g
        B[F.B_IDEAL_CONTACT] = float(self.ideal_contact)
        ce = self.contact_estimator
        B[F.B_ON_N], B[F.B_OFF_N] = ce.on_N, ce.off_N
        g = ce.geom
        B[F.B_L1], B[F.B_L2] = g.l1_m, g.l2_m
        B[F.B_MA], B[F.B_MB], B[F.B_MSD:F.B_MSD + 4] = ce.mass.weighted_point
        B[F.B_SD:F.B_SD + 4] = g.side_d_m
        B[F.B_PRESS] = -1.0 if self.setup.press_leg is None else float(self.setup.press_leg)
        B[F.B_TAU_MAX] = self.tau_max_Nm
        B[F.B_GRF] = float(self._grf_idx is not None)
        sl = self.inner_slices
        B = np.concatenate([B, self._k1])
        B[F.B_TILT:F.B_TILT + 4] = self._tilt_bias
        B[F.B_GYRO_BIAS:F.B_GYRO_BIAS + 3] = self._gyro_bias
        self._gyro_bias = B[F.B_GYRO_BIAS:F.B_GYRO_BIAS + 3]       # drawn in place by initialize()
        ix = self.ix
        IX = np.zeros(F.X_SIZE, dtype=np.intp)
        IX[F.X_QADR:F.X_QADR + 12], IX[F.X_DADR:F.X_DADR + 12] = ix.motor_qadr, ix.motor_dadr
        IX[F.X_COL:F.X_COL + 5] = [sl[f].start for f in _INNER_ARRAYS]
        d = F.X_DIX
        IX[d + F.D_LOAD_Q:d + F.D_LOAD_Q + 12], IX[d + F.D_LOAD_V:d + F.D_LOAD_V + 12] = ix.load_qadr, ix.load_dadr
        knee = np.arange(2, N_JOINTS, 3)
        for leg, j in enumerate(knee):        # tau_wire = K_w rotor - c K_w swing - K_w knee (the S matrix)
            terms = sorted([(int(ix.motor_qadr[j]), self.K_w), (int(ix.motor_qadr[j - 1]), -self.drive.c * self.K_w),
                            (int(ix.knee_qadr[leg]), -self.K_w)])
            for i, (a, c) in enumerate(terms):
                IX[d + F.D_WIRE + 3 * leg + i], B[F.B_WIRE + 3 * leg + i] = a, c
        IX[d + F.D_COL_QM] = sl["q_motor"].start
        assert [sl[f].start - sl["q_motor"].start for f in _DERIVED] == [0, 12, 24, 36, 48]
        IX[F.X_MS:F.X_MS + 8] = [self._ms[f].start for f, _ in _MEAS]
        IX[F.X_S_QUAT], IX[F.X_S_GYRO], IX[F.X_S_ACC] = self._s_quat.start, self._s_gyro.start, self._s_acc.start
        IX[F.X_S_PRESS] = -1 if self._s_press is None else self._s_press.start
        if self._grf_idx is not None:
            IX[F.X_GRF:F.X_GRF + 12] = self._grf_idx.ravel()
        assert len(self._warn_ids_t) == 4
        IX[F.X_WARN:F.X_WARN + 4] = self._warn_ids_t
        n = self._cur_noise.size
        NZ = np.zeros(2 * n + 12 + 9)         # current noise | encoder noise | velocity and IMU noise
        return {"B": B, "IX": IX, "NZ": NZ, "cur": NZ[:n].reshape(self._cur_noise.shape), "sensor_draws": NZ[n:],
                "n_enc": n if (not self.ideal_sensors and self._sd_q > 0.0) else 0, "cw": np.zeros(51),
                "toff": np.array([self.truth_slices[f].start for f in ("q_load", "com_m", "trunk_pos_m",
                                                                       "trunk_quat_wxyz", "foot_pos_world_m",
                                                                       "contact")], dtype=np.int64),
                "s_com": self._s_com.start, "foot_site": np.ascontiguousarray(self.ix.foot_site, dtype=np.intp),
                "xpos": self.data.xpos, "xquat": self.data.xquat}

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
        first cycles take the load (the sag over the ~3 ms current rise is ~0.1 mm). The IMU's
        biases are drawn here (per seed).
        """
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        self._epoch += 1                   # truth() recomputes after a reset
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
        # sensor state: biases, encoder and velocity filter at rest
        if self._sd_gyro_b > 0.0:
            self._rng.standard_normal(out=self._gyro_bias)
            self._gyro_bias *= self._sd_gyro_b
        else:
            self._gyro_bias[:] = 0.0
        if self._sd_tilt_b > 0.0:
            b = self._rng.standard_normal(2) * self._sd_tilt_b
            self._tilt_bias = _small_rotation(float(b[0]), float(b[1]))
        else:
            self._tilt_bias = (1.0, 0.0, 0.0, 0.0)
        self._imu_next_t = 0.0
        np.take(d.qpos, self.ix.motor_qadr, out=self._theta)
        self._quantise(self._theta)
        np.copyto(self._theta_prev, self._theta)
        self._vel_f[:] = 0.0
        for k in range(self.n_sub):                      # fill the buffer with the start state
            for dst, src in zip(self._il_rows[k] + self._raw_rows[k], self._il_arrays + (d.qpos, d.qvel), strict=True):
                dst[:] = src
        self._tcol[:] = d.time
        np.matmul(self._raw, self._S, out=self._derived_out)
        self.contact_estimator.reset()
        self._measure()
        self._ring[:] = self._meas
        self._ring_w = 0
        self._publish()
        self._initialized = True
        return self._obs

    def apply_action(self, action: Action) -> Action:
        """Map ``tau_ref`` to motor torques, limit them to +-max torque, run one outer period.

        Returns the applied action in joint space (a preallocated object, overwritten next call).
        Raises :class:`SimulationDiverged` on NaN / runaway velocities / MuJoCo instability.
        """
        if not self._initialized:
            self.initialize()
        if self.use_fused and self._fz is not None:
            return self._apply_fused(action)
        prof = self.profiler
        if prof is not None:
            t0 = time.perf_counter_ns()
            t_fw = 0
        m, d = self.model, self.data
        tau_m = self._tau_m
        drive = self.drive
        drive.joint_torque_to_motor(action.tau_ref_Nm, out=tau_m)
        np.minimum(tau_m, self.tau_max_Nm, out=tau_m)          # = np.clip, without
        np.maximum(tau_m, -self.tau_max_Nm, out=tau_m)         # its wrapper's cost
        drive.motor_torque_to_joint(tau_m, out=self._applied.tau_ref_Nm)
        if self._fext_on:
            self._update_fext()
        il = self.inner_loop
        if self._sigma_i > 0.0:
            self._rng_il.standard_normal(out=self._cur_noise)
            self._cur_noise *= self._sigma_i
        robot_sensors = not self.ideal_sensors
        if robot_sensors and self._sd_q > 0.0:
            self._rng.standard_normal(out=self._enc_noise)
            self._enc_noise *= self._sd_q
        step1, step2 = self._mj.mj_step1, self._mj.mj_step2
        qpos, qvel, ctrl = self._qpos, self._qvel, self._ctrl
        copyto, take = np.copyto, np.take
        dadr, omega = self.ix.motor_dadr, self._omega
        il_arrays = self._il_arrays
        noisy_i = self._sigma_i > 0.0
        # Sensors are outputs only (nothing in the dynamics reads them) and are read once per
        # outer period: they are computed in the last physics step of the period only.
        opt = m.opt
        flags = opt.disableflags
        opt.disableflags = flags | self._dsbl_sensor
        n_phys = self.n_phys
        try:
            last = self.n_sub - 1
            for k in range(self.n_sub):
                if prof is not None:
                    ta = time.perf_counter_ns()
                # firmware tick: encoders and current sampled now, new voltage command
                if robot_sensors:
                    self._encoder_tick(k)
                il.tick(tau_m, self._cur_noise[k] if noisy_i else None)
                if prof is not None:
                    t_fw += time.perf_counter_ns() - ta
                for p in range(n_phys):
                    if k == last and p == n_phys - 1:
                        opt.disableflags = flags
                    take(qvel, dadr, out=omega)          # motor speeds of the step
                    copyto(ctrl, il.advance(omega))
                    step2(m, d)
                    step1(m, d)
                for dst, src in zip(self._il_rows[k], il_arrays, strict=True):
                    copyto(dst, src)
                rq, rv = self._raw_rows[k]
                copyto(rq, qpos)
                copyto(rv, qvel)
        finally:
            opt.disableflags = flags
        if prof is not None:
            t2 = time.perf_counter_ns()
        np.add(self._k1, self._steps * self.timestep_s, out=self._tcol)
        self._steps += self.n_sub * n_phys
        np.matmul(self._raw, self._S, out=self._derived_out)
        self._check_divergence()
        self._measure()
        self._publish()
        if prof is not None:
            _profile_row(prof, t0, t_fw, t2)
        return self._applied

    def _apply_fused(self, action: Action) -> Action:
        """:meth:`apply_action` through :mod:`scitdog_cli.backends.sim.tick` (same operations, same random
        streams in the same order)."""
        prof = self.profiler
        if prof is not None:
            t0 = time.perf_counter_ns()
            t_fw = 0
        fz = self._fz
        assert fz is not None               # apply_action takes this path only with the fused set-up
        F = _tk
        m, d = self.model, self.data
        tau_ref = action.tau_ref_Nm
        if not (type(tau_ref) is np.ndarray and tau_ref.dtype == np.float64 and tau_ref.shape == (N_JOINTS,)
                and tau_ref.flags.c_contiguous):
            tau_ref = np.ascontiguousarray(tau_ref, dtype=float).reshape(N_JOINTS)
        if self._fext_on:
            self._update_fext()
        robot_sensors = not self.ideal_sensors
        if self._sigma_i > 0.0:
            self._rng_il.standard_normal(out=fz["cur"])
        # every draw of the sensor generator this period, in the numpy path's order: encoder
        # noise (n_sub x 12), then at the period's end velocity noise (12) and the IMU's (3 per
        # noisy channel, only at an IMU sample)
        t_end = (self._steps + self.n_sub * self.n_phys) * self.timestep_s
        imu_sample = self._imu_due(t_end)
        n_enc = fz["n_enc"]
        nd = n_enc + (12 if (robot_sensors and self._sd_dq > 0.0) else 0)
        if imu_sample:
            nd += 3 * ((self._sd_tilt > 0.0) + (self._sd_gyro > 0.0) + (self._sd_acc > 0.0))
        draws = fz["sensor_draws"]
        if nd:
            if n_enc:
                self._rng.standard_normal(out=draws[:nd])
            else:                      # no encoder draws: the period-end draws follow the block
                self._rng.standard_normal(out=draws[self._cur_noise.size:self._cur_noise.size + nd])
        qpos, qvel, ctrl = self._qpos, self._qvel, self._ctrl
        B, FW, EN, sat, IX, NZ = fz["B"], self.inner_loop.state_rows, self._en, self.inner_loop.saturated, fz["IX"], fz["NZ"]
        ibuf = self.inner_buf
        B[F.B_T_BASE] = self._steps * self.timestep_s
        fw_tick, applied = F.fw_tick, self._applied.tau_ref_Nm
        cp = self._cp
        if cp is not None and self.compiled_period:
            # the whole period in one compiled call (tick.period): the same kernels and MuJoCo
            # calls in the same order as below; the IMU's and the latency ring's bookkeeping
            # depend on the period's end time only, so they are done before it
            w, r = self._period_end_bookkeeping(imu_sample, t_end, B)
            ce, L = self.contact_estimator, self._latency
            ok = F.period(cp["C"], cp["dflags"], self._dsbl_sensor, self.n_phys, self.merged_steps, B, FW, EN, sat, qpos,
                          qvel, ctrl, NZ, ibuf, IX, tau_ref, applied, self._sd, self._imu_held, imu_sample,
                          self._meas, self._grf, self._ring, w, r, self._obs_flat, self._obs.foot_contact,
                          ce.contact, ce.normal_force_N, fz["cw"], self._warn_number)
            if prof is not None:               # the firmware ticks are inside the one call: all "physics"
                t2 = time.perf_counter_ns()
            self._steps += self.n_sub * self.n_phys
            if ok != self._warn_count:
                self._check_divergence()
            self._obs.t_s = max(0.0, self._steps * self.timestep_s - L * self.dt_outer_s)
            if prof is not None:
                _profile_row(prof, t0, 0, t2)
            return self._applied
        step1, step2 = self._mj.mj_step1, self._mj.mj_step2
        opt = m.opt
        flags = opt.disableflags
        opt.disableflags = flags | self._dsbl_sensor
        n_phys = self.n_phys
        try:
            last = self.n_sub - 1
            merged = self.merged_steps and prof is None and n_phys == 1 and last >= 1
            if merged:
                # the same MuJoCo work in fewer calls: step2, then (step1 + step2) = mj_step per
                # firmware tick, and the period's last step1; fw_tick reads only qpos/qvel, which
                # step2 integrates, so it may run before the step1 of its step
                # (test_mj_step_equals_step2_then_step1...: bit-identical qpos/qvel)
                mj_step = self._mj.mj_step
                fw_tick(0, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, tau_ref, applied)
                step2(m, d)
                for k in range(1, last):
                    fw_tick(k, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, tau_ref, applied)
                    mj_step(m, d)
                fw_tick(last, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, tau_ref, applied)
                opt.disableflags = flags       # the period's last step computes the sensors
                mj_step(m, d)
                step1(m, d)
            for k in range(0 if merged else self.n_sub):
                if prof is not None:
                    ta = time.perf_counter_ns()
                fw_tick(k, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, tau_ref, applied)
                if prof is not None:
                    t_fw += time.perf_counter_ns() - ta
                for p in range(n_phys):
                    if p:
                        F.substep(B, FW, EN, qvel, ctrl, IX)
                    if k == last and p == n_phys - 1:
                        opt.disableflags = flags
                    step2(m, d)
                    step1(m, d)
        finally:
            opt.disableflags = flags
        if prof is not None:
            t2 = time.perf_counter_ns()
        self._steps += self.n_sub * n_phys
        w, r = self._period_end_bookkeeping(imu_sample, t_end, B)
        ce, L = self.contact_estimator, self._latency
        ok = F.period_end(B, FW, EN, qpos, qvel, ibuf, IX, self._sd, self._imu_held, NZ, imu_sample, self._meas,
                          self._grf, self._ring, w, r, self._obs_flat, self._obs.foot_contact, ce.contact,
                          ce.normal_force_N, fz["cw"], self._warn_number)
        if ok != self._warn_count:            # -1: diverged; else MuJoCo warned since the last check
            self._check_divergence()         # diagnoses and raises
        self._obs.t_s = max(0.0, self._steps * self.timestep_s - L * self.dt_outer_s)
        if prof is not None:
            _profile_row(prof, t0, t_fw, t2)
        return self._applied

    def segment_arrays(self) -> dict | None:
        """What a compiled run segment (:mod:`scitdog_cli.engine.segment`) needs to run this
        backend's periods itself, or None when the periods do not run as :func:`.tick.period`
        (no compiled period, an external force, the bench's profiler). Built once; the arrays
        are the backend's own (written in place); the scalar state is passed in and out
        (:meth:`segment_state`, :meth:`set_segment_state`)."""
        if not (self.use_fused and self._fz is not None and self._cp is not None and self.compiled_period):
            return None
        if self._fext_on or self.profiler is not None:
            return None
        if not self._initialized:
            self.initialize()
        fz, cp = self._fz, self._cp
        robot_sensors = not self.ideal_sensors
        n = self._cur_noise.size
        ce = self.contact_estimator
        return {"C": cp["C"], "dflags": cp["dflags"], "dsbl": int(self._dsbl_sensor), "n_phys": int(self.n_phys),
                "merged": bool(self.merged_steps), "B": fz["B"], "FW": self.inner_loop.state_rows, "EN": self._en,
                "sat": self.inner_loop.saturated, "qpos": self._qpos, "qvel": self._qvel, "ctrl": self._ctrl,
                "NZ": fz["NZ"], "ibuf": self.inner_buf, "IX": fz["IX"], "applied": self._applied.tau_ref_Nm,
                "sdata": self._sd, "imu": self._imu_held, "meas": self._meas, "grf": self._grf, "ring": self._ring,
                "obs_flat": self._obs_flat, "foot": self._obs.foot_contact, "est_contact": ce.contact,
                "est_fn": ce.normal_force_N, "cw": fz["cw"], "warn": self._warn_number,
                "n_cur": n if self._sigma_i > 0.0 else 0, "cur_size": n, "n_enc": int(fz["n_enc"]),
                "n_dq": 12 if (robot_sensors and self._sd_dq > 0.0) else 0,
                "n_imu": 3 * ((self._sd_tilt > 0.0) + (self._sd_gyro > 0.0) + (self._sd_acc > 0.0)),
                "timestep_s": float(self.timestep_s), "imu_period_s": float(self._imu_period), "latency": int(self._latency),
                "rng_current": self._rng_il, "rng_sensors": self._rng,
                "tv": self.truth_vector, "toff": fz["toff"], "last_load": self._last_load, "s_com": int(fz["s_com"]),
                "xpos": fz["xpos"], "xquat": fz["xquat"], "body": int(self.ix.trunk_body), "site_xpos": self._site_xpos,
                "foot_site": fz["foot_site"], "contact_N": float(self._contact_N), "truth_contact": self._truth["contact"],
                "dq_load_at": int(self.truth_slices["dq_load"].start), "q_load_at": int(self.truth_slices["q_load"].start)}

    def segment_state(self) -> tuple[int, int, float, int, bool]:
        """The scalar state a compiled segment carries: physics steps so far, the latency ring's
        write slot, the next IMU sample time, MuJoCo's warning count, and whether the truth
        arrays hold the state now. The parameter vector gets the IMU's tilt bias, as every IMU
        sample of the period's path copies it (drawn per seed by :meth:`initialize`)."""
        fz = self._fz
        if fz is not None:
            fz["B"][_tk.B_TILT:_tk.B_TILT + 4] = self._tilt_bias
        return (self._steps, self._ring_w, self._imu_next_t, self._warn_count,
                self._truth_at == (self._steps, self._epoch))

    def set_segment_state(self, steps: int, ring_w: int, imu_next_t: float, truth_now: bool) -> None:
        """Take back the scalar state after a compiled segment (see :meth:`segment_state`)."""
        self._steps, self._ring_w, self._imu_next_t = int(steps), int(ring_w), float(imu_next_t)
        self._obs.t_s = max(0.0, self._steps * self.timestep_s - self._latency * self.dt_outer_s)
        self._truth_at = (self._steps, self._epoch) if truth_now else None

    def truth_arrays(self) -> dict[str, np.ndarray]:
        """The truth arrays as :meth:`truth` last filled them (not recomputed: after a compiled
        segment's tick, the state at that tick's start, as a tick's recorder sees them)."""
        return self._truth

    def check_divergence(self) -> None:
        """Raise :class:`~scitdog_cli.errors.SimulationDiverged` with the diagnosis if the state
        after the last period is not sound (what every period checks)."""
        self._check_divergence()

    def _period_end_bookkeeping(self, imu_sample: bool, t_end: float, B: np.ndarray) -> tuple[int, int]:
        """What the period's end needs before its compiled part, in the block path's order: the
        IMU's advance to ``t_end`` (with its tilt bias into ``B``) and the latency ring's slots
        ``(write, read)`` (both 0 without latency)."""
        if imu_sample:
            self._imu_advance(t_end)
            B[_tk.B_TILT:_tk.B_TILT + 4] = self._tilt_bias
        return self._ring_advance() if self._latency else (0, 0)

    def get_latest_observation(self) -> Observation:
        return self._obs

    def shutdown(self) -> None:
        """Nothing to stop in simulation; zero the controls (idempotent)."""
        if getattr(self, "data", None) is not None:
            self._ctrl[:] = 0.0

    def truth(self) -> dict[str, np.ndarray]:
        """Ground truth after the last outer cycle (preallocated arrays, overwritten in place).

        The float arrays are views into :attr:`truth_vector` (layout :data:`TRUTH_FIELDS`, with
        ``contact`` as 0/1); ``truth()["contact"]`` is a bool array. A second call before the
        next step (or reset) returns the same arrays without recomputing them.
        """
        if self._truth_at == (self._steps, self._epoch):   # nothing stepped since the last call
            return self._truth
        self._truth_at = (self._steps, self._epoch)
        t, d = self._truth, self.data
        if self.use_fused and self._fz is not None:
            fz = self._fz
            _tk.truth(self.truth_vector, fz["toff"], self._last_load, self._sd, fz["s_com"], fz["xpos"], fz["xquat"],
                         self.ix.trunk_body, self._site_xpos, fz["foot_site"], self._grf, self._contact_N,
                         t["contact"])
            return t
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
        warned = [nm for nm, i in zip(("bad qpos", "bad qvel", "bad qacc", "bad ctrl"), self._warn_ids, strict=True)
                  if int(self._warn_number[i]) > 0]
        self._warn_count = self._warnings()
        raise SimulationDiverged(pre + f"MuJoCo reported {', '.join(warned)} (MuJoCo resets the state "
                                 "when this happens)")

    def _quantise(self, x: np.ndarray) -> None:
        if self._enc_res > 0.0:
            x *= self._enc_inv
            np.rint(x, out=x)
            x *= self._enc_res

    def _encoder_tick(self, k: int) -> None:
        """The firmware's encoder sample and velocity estimate at the start of tick ``k``
        (:func:`scitdog_cli.backends.sim.tick.encoder_tick`)."""
        _tk.encoder_tick(self._qpos, self.ix.motor_qadr, self._enc_noise[k], self._sd_q > 0.0, self._enc_res,
                         self._enc_inv, self._inv_dt_fw, self._vel_a, self._theta, self._theta_prev, self._vel_f)

    def _measure(self) -> None:
        """Fill the measurement vector from the state after the last physics step."""
        mv, drive = self._mv, self.drive
        if self.ideal_sensors:
            drive.motor_to_joint(self._last["q_motor"], out=mv["q_motor"])
            drive.motor_to_joint(self._last["dq_motor"], out=mv["dq_motor"])
        else:
            drive.motor_to_joint(self._theta_prev, out=mv["q_motor"])
            dq = drive.motor_to_joint(self._vel_f, out=mv["dq_motor"])
            if self._sd_dq > 0.0:
                self._rng.standard_normal(out=self._noise12)
                self._noise12 *= self._sd_dq
                dq += self._noise12
        il = self.inner_loop
        np.copyto(mv["current_A"], il.i_meas_A)
        tm = mv["tau_measured_Nm"]
        np.multiply(il.i_meas_A, self.K_I, out=tm)
        drive.motor_torque_to_joint(tm, out=tm)
        self._measure_imu()
        grf = self._grf
        if self._grf_idx is not None:
            np.take(self._sd, self._grf_idx, out=grf)
        else:
            grf[:] = 0.0
        if self._sd_press is not None:                  # set with _s_press
            grf[self.setup.press_leg] += self._sd_press
        np.greater(self._grf_z, self._contact_N, out=mv["contact"])   # true switch, bool -> 0/1 float

    def _imu_due(self, t: float) -> bool:
        """An IMU sample is taken at the end of the period that ends at ``t`` (s)."""
        return t + 1e-12 >= self._imu_next_t

    def _imu_advance(self, t: float) -> None:
        """The next IMU sample time after a sample at ``t``."""
        self._imu_next_t += self._imu_period
        if self._imu_next_t <= t:             # (first sample, or a period below the outer one)
            self._imu_next_t = t + self._imu_period

    def _ring_advance(self) -> tuple[int, int]:
        """Advance the latency ring (``latency`` periods): the slot to write this period's
        measurement into and the slot the observation reads, ``latency`` periods older."""
        L = self._latency
        self._ring_w = (self._ring_w + 1) % (L + 1)
        return self._ring_w, (self._ring_w - L) % (L + 1)

    def _measure_imu(self) -> None:
        """IMU sample (at its own rate, held in between) with tilt/gyro biases and noise."""
        mv, sd, held = self._mv, self._sd, self._imu_held
        t = self._steps * self.timestep_s
        if self._imu_due(t):
            self._imu_advance(t)
            q = tuple(sd[self._s_quat].tolist())
            if self._sd_tilt > 0.0 or self._tilt_bias[0] != 1.0:
                q = _qmul(q, self._tilt_bias)
                if self._sd_tilt > 0.0:
                    self._rng.standard_normal(out=self._noise3)
                    n = self._noise3 * self._sd_tilt
                    q = _qmul(q, _small_rotation(float(n[0]), float(n[1])))
            held[0:4] = q
            g = held[4:7]
            g[:] = sd[self._s_gyro]
            g += self._gyro_bias
            if self._sd_gyro > 0.0:
                self._rng.standard_normal(out=self._noise3)
                self._noise3 *= self._sd_gyro
                g += self._noise3
            a = held[7:10]
            a[:] = sd[self._s_acc]
            if self._sd_acc > 0.0:
                self._rng.standard_normal(out=self._noise3)
                self._noise3 *= self._sd_acc
                a += self._noise3
        mv["imu_quat"][:] = held[0:4]
        mv["imu_gyro"][:] = held[4:7]
        mv["imu_acc"][:] = held[7:10]

    def _publish(self) -> None:
        """Push the measurement through the latency ring buffer into the Observation, then the
        contact: the torque-based estimator on the delayed measurements (or the delayed true switch)."""
        L = self._latency
        if L == 0:
            np.copyto(self._obs_flat, self._meas)
        else:
            w, r = self._ring_advance()
            self._ring[w] = self._meas
            self._obs_flat[:] = self._ring[r]
        o = self._obs
        if self.ideal_contact:
            np.greater(self._obs_contact, 0.5, out=o.foot_contact)
        else:
            w, x, y, z = o.imu_quat.tolist()      # gravity in the body frame from the IMU attitude
            gb = self._g_body
            gb[0] = -self._g * 2.0 * (x * z - w * y)
            gb[1] = -self._g * 2.0 * (y * z + w * x)
            gb[2] = -self._g * (1.0 - 2.0 * (x * x + y * y))
            np.copyto(o.foot_contact, self.contact_estimator.update(o.q_motor, o.tau_measured_Nm, gb))
        o.t_s = max(0.0, self._steps * self.timestep_s - L * self.dt_outer_s)
