"""The optional numba kernels (scitdog_cli._kernels) against the numpy code they replace.

Each test runs the numpy path and the kernel path on the same inputs and requires identical
outputs (``np.array_equal``, i.e. bit for bit, NaN positions included). Skipped without numba.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scitdog_cli import _kernels

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")


def _robot():
    from scitdog_cli.config import Project

    return Project.load(ROOT).robot


def _kin_pair():
    from scitdog_cli.model.kinematics import LegGeometry
    from scitdog_cli.model.leg_dynamics import LegMassModel, LegModelKinematics

    robot = _robot()
    geom = LegGeometry.from_robot(robot)
    mass = LegMassModel.from_robot(robot)
    a, b = LegModelKinematics(geom, mass), LegModelKinematics(geom, mass)
    a.use_kernel, b.use_kernel = False, True
    return a, b


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")   # the NaN/inf injected below
def test_leg_kinematics_kernel_equals_numpy():
    a, b = _kin_pair()
    rng = np.random.default_rng(5)
    g = np.array([0.3, -0.2, -9.81])
    for t in range(3000):
        scale = (0.3, 2.0, 40.0)[t % 3]
        q = rng.normal(0.0, scale, 12)
        dq = rng.normal(0.0, 10 * scale, 12)
        if t == 7:
            q[4] = np.nan
        if t == 8:
            dq[2] = np.inf
        if t == 9:
            q[2] = np.pi                                # full fold-back: r at its minimum
        for k in (a, b):
            k.update(q, dq)
        outs = []
        for k in (a, b):
            tg = k.gravity_torque(g, np.zeros((4, 3)))
            tc = k.coriolis_torque(np.zeros((4, 3)))
            outs.append([k.q, k.dq, k._T, k._pos, k._jac, k.p, k.J, k.Jm, k.pdot, k.r, k.rdot,
                         k._AB, k._BB, k._V, k.sd_trig, tg, tc, k._acc])
        for x, y in zip(*outs):
            assert np.array_equal(x, y, equal_nan=True)
        # the compliance law's radial_of_point reads the kernel's SD rows
        x_des = rng.normal(0.0, 0.2, (4, 3))
        xd_des = rng.normal(0.0, 1.0, (4, 3))
        ro = [np.zeros(4) for _ in range(4)]
        a.radial_of_point(x_des, xd_des, ro[0], ro[1])
        b.radial_of_point(x_des, xd_des, ro[2], ro[3])
        assert np.array_equal(ro[0], ro[2], equal_nan=True) and np.array_equal(ro[1], ro[3], equal_nan=True)


def test_estimator_kernel_equals_numpy():
    from scitdog_cli.control.estimator import LoadVelocityEstimator
    from scitdog_cli.model.motor_leg import MotorLegParams

    mlp = MotorLegParams.from_robot(_robot())
    a, b = LoadVelocityEstimator(mlp, dt_s=1e-3), LoadVelocityEstimator(mlp, dt_s=1e-3)
    a.use_kernel, b.use_kernel = False, True
    rng = np.random.default_rng(2)
    w0 = rng.normal(0.0, 5.0, 12)
    a.reset(w0); b.reset(w0)
    for t in range(2000):
        w = rng.normal(0.0, 5.0, 12) * (1 + t % 7)
        if t % 100 == 50:
            m = rng.random(12) < 0.3
            a.reset(w, mask=m); b.reset(w, mask=m)
        ra, rb = a.step(w), b.step(w)
        assert np.array_equal(ra, rb)
        for n in ("_x1", "_x2", "_t1", "_t2", "_omega_m_held", "omega_l_hat"):
            assert np.array_equal(getattr(a, n), getattr(b, n)), n


@pytest.mark.parametrize("controller", ["nonlinear", "exp"])
def test_compliance_kernel_equals_numpy(controller):
    from scitdog_cli.control.compliance import ComplianceLaw, radial_wire_stiffness
    from scitdog_cli.model.kinematics import LegGeometry
    from scitdog_cli.model.leg_dynamics import LegMassModel, LegModelKinematics

    robot = _robot()
    geom = LegGeometry.from_robot(robot)
    mass = LegMassModel.from_robot(robot)
    q_nom = np.tile(np.asarray(robot.leg.stand_q_rad, float), (4, 1))
    laws = []
    kw = radial_wire_stiffness(robot.wire.K_w, geom, q_nom)
    sched = {"nonlinear": ({"type": "sech", "k1": 500, "k2": 500, "kc": 30},
                           {"type": "erf", "k1": 50, "k2": 100, "kc": 5}),
             "exp": ({"type": "exponential", "k": 125, "e_unit_m": 0.01}, {"type": "constant", "k": 80.0})}[controller]
    specs = [(sched[0], sched[1], None), (sched[0], sched[1], kw)]
    for stiff, damp, kw in specs:
        pair = []
        for uk in (False, True):
            kin = LegModelKinematics(geom, mass)
            kin.use_kernel = uk
            law = ComplianceLaw(geom, stiff, damp, K_w_cart=kw, kinematics=kin)
            law.use_kernel = uk
            pair.append((kin, law))
        laws.append(pair)
    rng = np.random.default_rng(9)
    for t in range(1500):
        q = q_nom + rng.normal(0.0, 0.3, (4, 3))
        dq = rng.normal(0.0, 5.0, (4, 3))
        x_des = rng.normal(0.0, 0.05, (4, 3)) + np.array([0.0, 0.0, -0.3])
        xd_des = rng.normal(0.0, 0.5, (4, 3))
        for pair in laws:
            outs = []
            for kin, law in pair:
                kin.update(q, dq)
                law.compute_shared(x_des, xd_des)
                outs.append([law.e, law.edot, law.r_des, law.rdot_des, law.e_r, law.edot_r, law.k_des, law.k_vs,
                             law.k_d, law._ke, law.tau_spring, law.tau_damper, law.tau, kin.d_radial, kin.ddot_radial, kin.odot])
            for x, y in zip(*outs):
                assert np.array_equal(x, y, equal_nan=True)


def test_feedforward_kernel_equals_numpy():
    from scitdog_cli.control.feedforward import FeedForward
    from scitdog_cli.model.motor_leg import MotorLegParams

    mlp = MotorLegParams.from_robot(_robot())
    a, b = FeedForward(mlp, n=12), FeedForward(mlp, n=12)
    a.use_kernel, b.use_kernel = False, True
    assert b._kargs is not None
    rng = np.random.default_rng(4)
    for t in range(2000):
        al, wm, wl, tc, tg = (rng.normal(0.0, (1 + t % 5) ** 2, 12) for _ in range(5))
        if t == 3:
            wm[1] = np.nan
        ra, rb = a.compute(al, wm, wl, tc, tg).copy(), b.compute(al, wm, wl, tc, tg)
        assert np.array_equal(ra, rb, equal_nan=True)
        for n in ("inertia_Nm", "friction_motor_Nm", "friction_load_Nm", "coriolis_Nm", "gravity_Nm", "total_Nm"):
            assert np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True), n


_KERNEL_CLASSES = ("scitdog_cli.model.leg_dynamics:LegModelKinematics", "scitdog_cli.control.inner_loop:InnerLoop",
                   "scitdog_cli.backends.sim.backend:SimBackend",
                   "scitdog_cli.control.compliance:ComplianceLaw", "scitdog_cli.control.estimator:LoadVelocityEstimator",
                   "scitdog_cli.control.feedforward:FeedForward", "scitdog_cli.control.leg_controller:LegController")


@pytest.mark.parametrize("exp,ctrl", [("impact", "nonlinear"), ("trot", "nonlinear")])
def test_whole_run_kernels_equal_numpy(exp, ctrl, tmp_path, monkeypatch):
    """A whole CI run with every kernel and with none: every logged field identical."""
    import importlib
    import sys

    sys.path.insert(0, str(ROOT / "tests"))
    from test_speed_invariance import signal_digest

    from scitdog_cli.config import Project
    from scitdog_cli.runner.run import run_experiment

    project = Project.load(ROOT)
    digests = []
    from scitdog_cli.backends.sim.backend import SimBackend
    from scitdog_cli.control.leg_controller import LegController

    monkeypatch.setattr(LegController, "use_fused", False)      # the per-block kernels, not the fused tick
    monkeypatch.setattr(SimBackend, "use_fused", False)
    for on in (True, False):
        for spec in _KERNEL_CLASSES:
            mod, cls = spec.split(":")
            monkeypatch.setattr(getattr(importlib.import_module(mod), cls), "use_kernel", on)
        r = run_experiment(project, exp, ctrl, out_dir=tmp_path / str(on), ci=True, progress=False)
        digests.append({k: v["payload_sha256"] for k, v in signal_digest(r.log).items()})
    assert digests[0] == digests[1]


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")   # the NaN/inf injected below
@pytest.mark.parametrize("electrics", ["rl", "ideal"])
@pytest.mark.parametrize("noise", [True, False])
def test_firmware_kernels_equal_numpy(electrics, noise):
    import dataclasses

    from scitdog_cli.control.inner_loop import InnerLoop, InnerLoopParams

    p = dataclasses.replace(InnerLoopParams.from_robot(_robot()), electrics=electrics)
    if not noise:
        p = dataclasses.replace(p, current_noise_A=0.0)
    a = InnerLoop(p, 12, rng=np.random.default_rng(3), physics_dt_s=1e-4)
    b = InnerLoop(p, 12, rng=np.random.default_rng(3), physics_dt_s=1e-4)
    a.use_kernel, b.use_kernel = False, True
    rng = np.random.default_rng(0)
    saturated = 0
    names = ("i_des_A", "i_meas_A", "i_out_A", "tau_filtered_Nm", "tau_out_Nm", "voltage_V", "saturated",
             "integral_As", "_y", "noise_A")
    for t in range(1500):
        if t % 25 == 0:
            ref = rng.normal(0.0, 30.0, 12)            # often beyond the 33 Nm limit
            w = rng.normal(0.0, 15.0, 12)              # and fast: the bus limit binds
            if t == 700:
                ref[3] = np.nan                        # NaN propagation as in numpy
                ref[4] = np.inf
            if t == 725:
                a.reset(); b.reset()
        for il in (a, b):
            il.tick(ref)
            il.advance(w)
            il.advance(w)
        for n in names:
            assert np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True), n
        if electrics == "rl":                          # the winding (winding_advance kernel)
            assert np.array_equal(a.elec.i_A, b.elec.i_A, equal_nan=True)
            assert np.array_equal(a.elec.i_mean_A, b.elec.i_mean_A, equal_nan=True)
        saturated += int(a.saturated.sum())
    assert saturated > 0


def test_contact_normal_kernel_equals_python_and_solve():
    J = np.random.default_rng(1).normal(size=(4, 3, 3))
    rhs = np.random.default_rng(2).normal(size=(4, 3))
    g = np.array([0.1, -0.2, -9.7])
    gh = g / np.linalg.norm(g)
    a, b = np.zeros(4), np.zeros(4)
    _kernels.contact_normal(J, rhs, gh, a)
    _kernels.contact_normal_py(J, rhs, gh, b)
    assert np.array_equal(a, b)
    f = np.linalg.solve(np.transpose(J, (0, 2, 1)), rhs[..., None])[..., 0]
    assert np.allclose(a, f @ gh, rtol=1e-10)


def test_encoder_kernel_equals_numpy():
    """Two simulated robots, encoder noise on, one with the numba encoder tick and one without:
    every observation and every firmware-tick row identical."""
    from scitdog_cli.backends.base import Action
    from scitdog_cli.backends.sim import SimBackend, SimSetup

    robot = _robot()
    a, b = (SimBackend(robot, SimSetup(base="fixed", floor=False), seed=2) for _ in range(2))
    a.use_kernel, b.use_kernel = False, True
    a.use_fused = b.use_fused = False
    for be in (a, b):
        be.initialize()
    act = Action()
    for k in range(60):
        act.tau_ref_Nm[:] = 4.0 * np.sin(0.3 * k + np.arange(12))
        a.apply_action(act)
        b.apply_action(act)
        oa, ob = a.get_latest_observation(), b.get_latest_observation()
        assert np.array_equal(oa.q_motor, ob.q_motor) and np.array_equal(oa.dq_motor, ob.dq_motor)
        assert np.array_equal(a.inner_buf, b.inner_buf)
    assert np.abs(oa.dq_motor).max() > 0.1


# ------------------------------------------------------------------ the fused tick (issue 14)
def _scale_close(a, b, rel):
    """``|a - b| <= rel * max|a|`` (the field's scale), NaN where NaN, shapes equal."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    m = ~np.isnan(a)
    if not m.any():
        return True
    scale = float(np.max(np.abs(a[m]))) if np.isfinite(a[m]).all() else np.inf
    return bool(np.all(np.abs(a[m] - b[m]) <= rel * scale)) or np.array_equal(a[m], b[m])


def _controller_pair(exp_name, controller, overrides=()):
    from scitdog_cli.config import Project
    from scitdog_cli.runner.run import controller_from_configs, controller_spec

    project = Project.load(ROOT, overrides=list(overrides))
    exp, _ = project.experiment(exp_name, list(overrides))
    spec = controller_spec(project, exp, controller, list(overrides))
    ref, fused = (controller_from_configs(project.robot, exp, spec) for _ in range(2))
    ref.use_fused = False
    assert fused._fz is not None, "the fused tick does not support this controller"
    return project.robot, ref, fused


def _random_obs(rng, q0, t, obs):
    obs.q_motor[:] = q0 + rng.normal(0.0, 0.25, 12)
    obs.dq_motor[:] = rng.normal(0.0, 4.0, 12) * (1 + t % 3)
    obs.tau_measured_Nm[:] = rng.normal(0.0, 8.0, 12)
    qq = rng.normal(size=4)
    obs.imu_quat[:] = qq / np.linalg.norm(qq) if t % 4 else (1.0, 0.0, 0.0, 0.0)
    obs.imu_gyro[:] = rng.normal(size=3)
    obs.foot_contact[:] = rng.random(4) < 0.6


@pytest.mark.parametrize("exp_name,controller,overrides", [
    ("impact", "nonlinear", ()),                                   # sech + erf, wire compensation, push task
    ("impact", "linear-hs-ld", (("robot.leg.knee_drive", "thigh"),)),   # constant gains, decoupled drive
    ("sine_tracking", "nonlinear-500-500", ()),                    # a moving reference: IK every tick
    ("spring_characteristic", "spring-exp", ()),                   # exponential spring, capped k_des
    ("trot", "nonlinear", ()),                                     # CPG and the gait's task force
    ("trot_speed", "nonlinear", (("inputs.balance.enabled", True),)),  # the balance reads x, xd, gyro
])
def test_fused_outer_tick_equals_numpy_blocks(exp_name, controller, overrides):
    """LegController.step fused (one numba call, two around the task force) against the
    block-by-block numpy path on random observations: every /outer signal and the torque
    command agree to rounding (the fused kernel sums small products in index order where numpy
    calls BLAS, and uses the C library's tanh/erf/cosh)."""
    from scitdog_cli.control.leg_controller import OUTER_SLICES
    from scitdog_cli.interfaces import Observation

    robot, ref, fused = _controller_pair(exp_name, controller, overrides)
    rng = np.random.default_rng(11)
    q0 = np.tile(np.asarray(robot.leg.stand_q_rad, float), 4)
    obs = [Observation(), Observation()]
    for c, o in zip((ref, fused), obs):
        c.reset(o)
        if hasattr(c.traj, "start"):
            c.traj.start(0.3)            # the gait (and the balance, which acts from its start)
    starts = 0
    task_max = 0.0
    for t in range(1500):
        _random_obs(rng, q0, t, obs[0])
        for name in ("q_motor", "dq_motor", "tau_measured_Nm", "imu_quat", "imu_gyro", "foot_contact"):
            getattr(obs[1], name)[:] = getattr(obs[0], name)
        ta = ref.step(obs[0], 1e-3 * t).tau_ref_Nm.copy()
        tb = fused.step(obs[1], 1e-3 * t).tau_ref_Nm.copy()
        assert _scale_close(ta, tb, 1e-11), (t, ta, tb)
        for name, sl in OUTER_SLICES.items():
            assert _scale_close(ref.sig_vector[sl], fused.sig_vector[sl], 1e-11), (t, name)
        starts += int(ref.sig["stance_start"].sum())
        task_max = max(task_max, float(np.abs(ref.sig["tau_task"]).max()))
    assert starts > 100                                  # the estimator's stance-start reset ran
    if exp_name.startswith("trot"):
        assert task_max > 1.0                            # the gait's (and the balance's) task force acted
    # the estimator state the fused tick advanced is the estimator's own
    assert _scale_close(ref.est.omega_l_hat, fused.est.omega_l_hat, 1e-11)


def test_fused_outer_tick_unreachable_target_and_wire_error():
    """The numpy path's fallbacks, fused: an unreachable foot target holds the measured angles
    with zero joint rates; a desired stiffness at the wire's raises eq. (10)'s error."""
    from scitdog_cli.interfaces import Observation

    robot, ref, fused = _controller_pair("impact", "nonlinear")
    obs = Observation()
    obs.q_motor[:] = np.tile(np.asarray(robot.leg.stand_q_rad, float), 4)
    for c in (ref, fused):
        c.reset(obs)
        c.traj.evaluate = lambda t, p, v, a: (p.fill(0.0), p.__setitem__((slice(None), 2), -2.0), v.fill(0.0),
                                              a.fill(0.0))
        c.step(obs, 0.0)
    assert np.array_equal(fused.sig["q_ref"], obs.q_motor) and not fused.sig["dq_ref"].any()
    assert _scale_close(ref.sig_vector, fused.sig_vector, 1e-11)
    fused._fz["P"][_fused_mod().P_KW:_fused_mod().P_KW + 4] = 1.0          # a wire softer than any k_des
    with pytest.raises(ValueError, match="eq. \\(10\\)"):
        fused.step(obs, 0.001)


def _fused_mod():
    from scitdog_cli import _fused

    return _fused


@pytest.mark.parametrize("setup", ["floor", "fixed"])
def test_fused_backend_equals_numpy(setup):
    """SimBackend.apply_action fused (one call per firmware tick and per period end) against the
    numpy path, sensor noise and the torque contact estimator on: observations, firmware rows,
    truth and the random streams agree (to rounding) over 300 periods."""
    from scitdog_cli.backends.base import Action
    from scitdog_cli.backends.sim import SimBackend, SimSetup

    robot = _robot()
    st = SimSetup() if setup == "floor" else SimSetup(base="fixed", floor=False)
    a, b = (SimBackend(robot, st, seed=4) for _ in range(2))
    a.use_fused = False
    oa, ob = a.initialize(), b.initialize()
    act = Action()
    rng = np.random.default_rng(1)
    for k in range(300):
        act.tau_ref_Nm[:] = rng.normal(0.0, 6.0, 12) + 3.0 * np.sin(0.05 * k)
        ra, rb = a.apply_action(act).tau_ref_Nm.copy(), b.apply_action(act).tau_ref_Nm
        assert np.array_equal(ra, rb)
        oa, ob = a.get_latest_observation(), b.get_latest_observation()
        assert oa.t_s == ob.t_s and np.array_equal(oa.foot_contact, ob.foot_contact)
        for n in ("q_motor", "dq_motor", "current_A", "tau_measured_Nm", "imu_quat", "imu_gyro", "imu_acc"):
            assert _scale_close(getattr(oa, n), getattr(ob, n), 1e-9), (k, n)
        assert _scale_close(a.inner_buf, b.inner_buf, 1e-9), k
        assert _scale_close(a.truth_vector if a.truth() else 0, b.truth_vector if b.truth() else 0, 1e-9), k
        assert np.array_equal(a.truth()["contact"], b.truth()["contact"])
    assert a._rng.bit_generator.state == b._rng.bit_generator.state          # same draws, same order
    assert a._rng_il.bit_generator.state == b._rng_il.bit_generator.state
    assert np.abs(oa.dq_motor).max() > 0.1


@pytest.mark.parametrize("setup", ["floor", "fixed"])
def test_merged_mujoco_calls_are_bit_identical(setup):
    """The fused period with its MuJoCo calls merged (mj_step2, mj_step per firmware tick,
    mj_step1) against the same fused period with mj_step2 + mj_step1 per step: every
    observation, firmware row, truth sample and sensor reading identical bit for bit over 300
    periods with contact, noise and the IMU."""
    from scitdog_cli.backends.base import Action
    from scitdog_cli.backends.sim import SimBackend, SimSetup

    robot = _robot()
    st = SimSetup() if setup == "floor" else SimSetup(base="fixed", floor=False)
    a, b = (SimBackend(robot, st, seed=4) for _ in range(2))
    a.merged_steps = False
    a.initialize(), b.initialize()
    act = Action()
    rng = np.random.default_rng(2)
    for k in range(300):
        act.tau_ref_Nm[:] = rng.normal(0.0, 6.0, 12) + 3.0 * np.sin(0.05 * k)
        assert np.array_equal(a.apply_action(act).tau_ref_Nm, b.apply_action(act).tau_ref_Nm)
        assert np.array_equal(a.inner_buf, b.inner_buf), k
        assert np.array_equal(a.truth_vector if a.truth() else 0, b.truth_vector if b.truth() else 0), k
        oa, ob = a.get_latest_observation(), b.get_latest_observation()
        for n in ("q_motor", "dq_motor", "current_A", "tau_measured_Nm", "imu_quat", "imu_gyro", "imu_acc",
                  "foot_contact"):
            assert np.array_equal(getattr(oa, n), getattr(ob, n)), (k, n)
        assert np.array_equal(a.data.sensordata, b.data.sensordata), k
        assert np.array_equal(a.data.qacc_warmstart, b.data.qacc_warmstart), k
    assert np.abs(oa.dq_motor).max() > 0.1


def test_truth_is_computed_once_per_step():
    from scitdog_cli.backends.base import Action
    from scitdog_cli.backends.sim import SimBackend, SimSetup

    b = SimBackend(_robot(), SimSetup(), seed=0)
    b.initialize()
    t1 = b.truth()["trunk_pos_m"].copy()
    b.data.xpos[:] = 0.0                       # not stepped: the cached sample stays
    assert np.array_equal(b.truth()["trunk_pos_m"], t1)
    act = Action()
    act.tau_ref_Nm[:] = 5.0
    for _ in range(20):
        b.apply_action(act)
    assert not np.array_equal(b.truth()["trunk_pos_m"], t1)
    b.initialize()
    assert np.array_equal(b.truth()["trunk_pos_m"], t1)


#: (experiment, controller, overrides): the impact at its default push and a trajectory experiment
#: (at 800 N per leg the knees strike their end stops in flight hard enough that rounding grows
#: into visible differences: a chaotic run, not a test of the arithmetic)
WHOLE_RUNS = [("impact", "nonlinear", []), ("sine_tracking", "nonlinear-500-500", [])]


@pytest.mark.parametrize("exp,ctrl,ov", WHOLE_RUNS)
def test_whole_run_fused_equals_numpy(exp, ctrl, ov, tmp_path, monkeypatch):
    """A whole CI run with the fused tick and with the numpy reference path: every logged field
    of /outer, /truth and /inner within 1e-7 of the field's scale (rounding, grown through the
    closed loop and the contacts: measured up to 4.2e-9 on the impact's landing; a wrong term
    shows at 1e-3 and more)."""
    from scitdog_cli.backends.sim.backend import SimBackend
    from scitdog_cli.config import Project
    from scitdog_cli.control.leg_controller import LegController
    from scitdog_cli.logs.reader import read_run
    from scitdog_cli.runner.run import run_experiment

    project = Project.load(ROOT)
    runs = []
    for on in (True, False):
        monkeypatch.setattr(LegController, "use_fused", on)
        monkeypatch.setattr(SimBackend, "use_fused", on)
        r = run_experiment(project, exp, ctrl, overrides=ov, out_dir=tmp_path / str(on), ci=True, progress=False)
        runs.append(read_run(r.log))
    a, b = runs
    n = 0
    for topic in ("/outer", "/truth", "/inner"):
        ca, cb = a.channels[topic], b.channels[topic]
        assert set(ca.fields) == set(cb.fields) and len(ca) == len(cb) > 100
        for name in ca.fields:
            assert _scale_close(ca[name], cb[name], 1e-7), f"{topic}.{name}"
            n += 1
    assert n >= 50


def test_mj_step_equals_step2_then_step1_but_costs_a_step1_per_period():
    """Why the backend keeps ``mj_step2`` + ``mj_step1`` per physics step instead of one
    ``mj_step``: from the same state and controls both give bit-identical ``qpos``/``qvel``
    (``mj_step`` = ``mj_step1`` + ``mj_step2``, and ``mj_step1`` of an unchanged state is
    deterministic), but after ``mj_step`` the position-stage quantities (site positions, the IMU
    attitude sensor, body poses) still describe the state *before* the step, so a period would
    need one more ``mj_step1`` at its end to measure: one position stage (collisions included)
    more per period, against one Python call less per step (docs/BENCHMARKS.md)."""
    import mujoco

    from scitdog_cli.backends.sim import SimBackend, SimSetup

    b = SimBackend(_robot(), SimSetup(), seed=0)
    b.initialize()
    m = b.model
    d1, d2 = mujoco.MjData(m), mujoco.MjData(m)
    for d in (d1, d2):
        d.qpos[:] = b.data.qpos
        d.qpos[2] += 0.02                                  # let it fall onto the floor: contacts
        mujoco.mj_forward(m, d)
    rng = np.random.default_rng(0)
    for k in range(400):
        u = rng.normal(0.0, 8.0, m.nu)
        d1.ctrl[:] = u
        mujoco.mj_step2(m, d1)
        mujoco.mj_step1(m, d1)
        d2.ctrl[:] = u
        mujoco.mj_step(m, d2)
        assert np.array_equal(d1.qpos, d2.qpos) and np.array_equal(d1.qvel, d2.qvel), k
    assert d1.ncon > 0
    # ... but d2's positions-stage outputs lag one step until another mj_step1
    assert not np.array_equal(d1.site_xpos, d2.site_xpos)
    mujoco.mj_step1(m, d2)
    assert np.array_equal(d1.site_xpos, d2.site_xpos) and np.array_equal(d1.sensordata, d2.sensordata)


def test_fused_gain_schedules_equal_the_classes():
    """The fused tick's gain evaluation (one scalar per call) against each schedule class of
    control/gains.py, on random, huge, infinite and NaN errors: equal to the last ulp of the C
    library's cosh/erf/expm1 (numpy/scipy have their own implementations)."""
    from scitdog_cli import _fused
    from scitdog_cli.control.gains import ConstantGain, ErfDamping, ExponentialSpring, SechStiffness

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0.0, 0.05, 400), rng.normal(0.0, 50.0, 100),
                        [0.0, -0.0, 1e300, -1e300, np.inf, -np.inf, np.nan]])
    cases = [(ConstantGain(700.0), (_fused.SCHED_CONSTANT, 700.0, 0.0, 0.0, 0.0)),
             (SechStiffness(500.0, 500.0, 30.0), (_fused.SCHED_SECH, 500.0, 500.0, 30.0, 0.0)),
             (ErfDamping(50.0, 100.0, 5.0), (_fused.SCHED_ERF, 50.0, 100.0, 5.0, 0.0)),
             (ExponentialSpring(125.0, 0.01), (_fused.SCHED_EXP, 125.0, 1.0 / 0.01, 700.0, 0.0)),
             (ExponentialSpring(125.0, 0.01, 0.04), (_fused.SCHED_EXP, 125.0, 1.0 / 0.01, 0.04 / 0.01, 0.0))]
    for sched, p in cases:
        ref = sched.evaluate(x)
        got = np.array([_fused._schedule(*p, float(v)) for v in x])
        assert np.allclose(got, ref, rtol=4e-16, atol=0.0, equal_nan=True), sched


def test_fused_small_solve_and_radial_equal_numpy():
    from scitdog_cli import _fused
    from scitdog_cli.model.kinematics import LegGeometry, radial_of_knee

    rng = np.random.default_rng(8)
    W = np.zeros(_fused.W_SIZE)
    for _ in range(2000):
        J = rng.normal(size=(3, 3))
        b = rng.normal(size=3)
        W[_fused.W_JR:_fused.W_JR + 9] = J.ravel()
        ok, *x = _fused._solve3(W, _fused.W_JR, *b)
        assert ok and np.allclose(x, np.linalg.solve(J, b), rtol=1e-9, atol=1e-12)
    W[_fused.W_JR:_fused.W_JR + 9] = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]]).ravel()
    assert not _fused._solve3(W, _fused.W_JR, 1.0, 2.0, 3.0)[0]        # singular: numpy raises
    geom = LegGeometry.from_robot(_robot())
    q = np.concatenate([rng.normal(-1.0, 1.5, 4000), [np.pi, -np.pi, 0.0, np.nan]])
    out_a, out_b = np.zeros(q.size), np.zeros(q.size)
    radial_of_knee(q, geom, out_a)
    _fused.radial_of_knee(q, 2.0 * geom.l1_m * geom.l2_m, geom.l1_m * geom.l1_m + geom.l2_m * geom.l2_m, out_b)
    assert np.array_equal(out_a, out_b, equal_nan=True)


def test_fused_robots_step_in_parallel_threads():
    """Two robots (controller + simulated backend, different seeds) stepped in two threads at
    once give exactly what each gives alone: the fused kernels share no state between instances
    (the batched engine runs robots on several threads)."""
    import threading

    from scitdog_cli.backends.sim import SimBackend
    from scitdog_cli.config import Project
    from scitdog_cli.runner.assembly import build_setup
    from scitdog_cli.runner.run import controller_from_configs, controller_spec

    project = Project.load(ROOT)
    exp, _ = project.experiment("impact", [])
    spec = controller_spec(project, exp, "nonlinear")

    def robot(seed):
        return (controller_from_configs(project.robot, exp, spec),
                SimBackend(project.robot, build_setup(exp, project.robot), seed=seed))

    def run(pair, out, n=300):
        ctrl, be = pair
        obs = be.initialize()
        ctrl.reset(obs)
        rows = []
        for k in range(n):
            be.apply_action(ctrl.step(obs, k * be.dt_outer_s))
            obs = be.get_latest_observation()
            be.truth()
            rows.append(np.concatenate([ctrl.sig_vector, be.inner_buf.ravel(), be.truth_vector]))
        out.append(np.array(rows))

    alone = []
    for seed in (1, 2):
        run(robot(seed), alone)
    pairs = [robot(1), robot(2)]
    assert pairs[0][0]._fz is not None and pairs[0][1]._fz is not None
    outs = [[], []]
    ths = [threading.Thread(target=run, args=(p, o)) for p, o in zip(pairs, outs)]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    for a, o in zip(alone, outs):
        assert np.array_equal(a, o[0])
    assert not np.array_equal(alone[0], alone[1])       # different seeds, different runs
