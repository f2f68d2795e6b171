"""Tests for the 5 kHz inner-loop model (paper Sec. 3.A, Fig. 4) against independent references:
the z-domain transfer function of the same discrete loop (scipy.signal.dlsim / dfreqresp), the
continuous closed loop (scipy.signal.step / freqresp) within the sampling-delay tolerance,
saturation and noise statistics."""
import dataclasses
import json
import math
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.signal
import yaml

from helpers import robot_ns
from scitdog_cli.control.inner_loop import (
    InnerLoop,
    InnerLoopParams,
    closed_loop_tf,
    torque_tracking_metrics,
)


def _robot():
    return robot_ns()


@pytest.fixture(scope="module")
def params():
    return InnerLoopParams.from_robot(_robot())


@pytest.fixture(scope="module")
def quiet(params):
    return dataclasses.replace(params, current_noise_A=0.0)


def _discrete_loop_tf(p):
    """I_out/I_des of the firmware loop built from its blocks in z (independent of InnerLoop):
    C(z) = kp + ki dt z/(z-1) (backward rectangle), G(z) = a z/(z-(1-a)) (exact ZOH of the
    low-pass), feedback through one sample of delay: T = C G / (1 + C G z^-1)."""
    dt = 1.0 / p.rate_hz
    a = 1.0 - math.exp(-2 * math.pi * p.cutoff_hz * dt)
    C_num = np.array([p.kp + p.ki * dt, -p.kp])        # (kp + ki dt) z - kp  over (z - 1)
    C_den = np.array([1.0, -1.0])
    G_num = np.array([a, 0.0])
    G_den = np.array([1.0, -(1.0 - a)])
    L_num = np.polymul(C_num, G_num)                    # C G
    L_den = np.polymul(C_den, G_den)
    # T = L_num z / (L_den z + L_num)   (multiply through by z for the z^-1)
    num = np.polymul(L_num, [1.0, 0.0])
    den = np.polyadd(np.polymul(L_den, [1.0, 0.0]), L_num)
    return num, den, dt


def _run(loop, tau_ref):
    out = np.empty_like(tau_ref)
    for k in range(tau_ref.shape[0]):
        out[k] = loop.step(tau_ref[k])
    return out


def test_from_robot(params):
    r = _robot()
    assert params.K_I_NmPerA == r.motor.K_I_NmPerA
    assert params.cutoff_hz == r.inner_loop.filter_cutoff_hz == 20.0
    assert params.tau_max_Nm == 33.0 and params.rate_hz == 5000.0
    assert math.isclose(params.i_max_A, 30.0)
    with pytest.raises(ValueError):
        dataclasses.replace(params, cutoff_hz=0.0)


def test_closed_loop_tf_closed_form(params):
    """Hand derivation: with ki = kp w_c the loop is first order, pole at -kp w_c."""
    num, den = closed_loop_tf(params)
    wc = 2 * math.pi * params.cutoff_hz
    assert math.isclose(np.polyval(num, 0) / np.polyval(den, 0), 1.0)  # no static error (PI)
    assert math.isclose(params.ki, params.kp * wc, rel_tol=1e-3)   # robot.yaml's choice
    poles = np.sort(np.roots(den).real)
    np.testing.assert_allclose(poles, np.sort([-wc, -params.kp * wc]), rtol=1e-3)
    # general case: C G / (1 + C G) evaluated directly at a test frequency
    s = 1j * 2 * math.pi * 37.0
    CG = (params.kp + params.ki / s) * wc / (s + wc)
    np.testing.assert_allclose(np.polyval(num, s) / np.polyval(den, s), CG / (1 + CG), rtol=1e-12)


def test_step_matches_z_domain_model(quiet):
    """The vectorised firmware model equals the block-diagram z-transfer function exactly."""
    num, den, dt = _discrete_loop_tf(quiet)
    n_steps = 400
    amps = np.array([5.0, -12.0, 20.0])
    loop = InnerLoop(quiet, n=3)
    tau_out = _run(loop, np.tile(amps, (n_steps, 1)))
    _, y = scipy.signal.dlsim((num, den, dt), np.ones(n_steps))
    np.testing.assert_allclose(tau_out / amps, np.tile(y, (1, 3)), rtol=0, atol=1e-12)
    assert not loop.saturated.any()


def test_step_matches_continuous_closed_loop(quiet):
    """Against scipy.signal.step of closed_loop_tf. Output k is the current over tick k, so it
    is compared with the continuous response at (k+1) dt. The remaining difference is the one
    sample of measurement delay, a phase lag w_b dt = 2 pi 60 Hz x 0.2 ms = 0.075 rad at the
    60 Hz loop bandwidth, i.e. a few percent of the step: tolerance 3 % of the step height."""
    loop = InnerLoop(quiet, n=1)
    n_steps = 300
    tau_out = _run(loop, np.full((n_steps, 1), 11.0))[:, 0] / 11.0
    dt = quiet.dt_s
    t = np.arange(n_steps + 1) * dt
    _, y = scipy.signal.step(closed_loop_tf(quiet), T=t)
    y = y[1:]
    err = np.abs(tau_out - y)
    assert np.max(err) < 0.03
    assert err[-1] < 1e-3          # no steady-state error, like the continuous PI loop
    # and it is not a trivially-passing comparison: without the (k+1) alignment it's worse
    assert np.max(np.abs(tau_out - np.concatenate([[0.0], y[:-1]]))) > np.max(err)


@pytest.mark.parametrize("f_hz", [5.0, 20.0, 60.0, 150.0])
def test_sinusoid_gain_phase(quiet, f_hz):
    """Sinusoidal torque reference: gain and phase match dfreqresp of the z-model tightly and
    freqresp of the continuous loop within the half-to-one-and-a-half sample delay."""
    loop = InnerLoop(quiet, n=1)
    dt = quiet.dt_s
    n_per = int(round(1 / (f_hz * dt)))
    n_steps = max(4000, 6 * n_per)
    t = np.arange(n_steps) * dt
    ref = 10.0 * np.sin(2 * np.pi * f_hz * t)
    out = _run(loop, ref[:, None])[:, 0]
    keep = t > 0.05                                   # loop time constant 2.7 ms: transient gone
    m = torque_tracking_metrics(t[keep], ref[keep], out[keep], f_hz)
    num, den, _ = _discrete_loop_tf(quiet)
    w = 2 * np.pi * f_hz
    _, Hd = scipy.signal.dfreqresp((num, den, dt), w=[w * dt])
    assert abs(m["gain"] - abs(Hd[0])) < 1e-6
    assert abs(m["phase_deg"] - np.degrees(np.angle(Hd[0]))) < 1e-4
    _, Hc = scipy.signal.freqresp(closed_loop_tf(quiet), w=[w])
    # sampling effects are first order in w dt (0.006 rad at 5 Hz, 0.19 rad at 150 Hz)
    assert abs(m["gain"] / abs(Hc[0]) - 1) < 0.4 * w * dt
    lead = np.radians(m["phase_deg"] - np.degrees(np.angle(Hc[0]))) / (w * dt)
    assert 0.4 < lead < 1.2, lead        # output k ~ continuous response at (k+1) dt
    # what the paper's Fig. 7 shows: good tracking well inside the bandwidth
    if f_hz <= 5.0:
        assert m["gain"] > 0.99 and m["rms_error_Nm"] < 0.15 * 10


def test_saturation_clamps_and_recovers_without_windup(quiet):
    loop = InnerLoop(quiet, n=2)
    dt = quiet.dt_s
    n_sat, n_rel = 1000, 1000                     # 200 ms saturated, then 200 ms released
    ref = np.empty((n_sat + n_rel, 2))
    ref[:n_sat] = [60.0, -60.0]
    ref[n_sat:] = [10.0, -10.0]
    out_sat = _run(loop, ref[:n_sat])
    # clamps exactly at +-33 Nm
    np.testing.assert_allclose(out_sat[200:], np.tile([33.0, -33.0], (n_sat - 200, 1)), rtol=0, atol=1e-12)
    assert np.all(np.abs(out_sat) <= 33.0 + 1e-12)
    # integral frozen near what holding 30 A needs (ki I = 30 A); integrating the 15 A error
    # over 200 ms would have given ki I = 1100 A
    np.testing.assert_allclose(np.abs(loop.integral_As) * quiet.ki, 30.0, rtol=0.1)
    out = np.concatenate([out_sat, _run(loop, ref[n_sat:])])
    # after release: settles on 10 Nm about as fast as the unsaturated loop does from 30 Nm,
    # and never undershoots (integrator or filter windup would pin it at 33 Nm, then dip)
    lin = InnerLoop(quiet, n=2)
    ref_lin = ref.copy()
    ref_lin[:n_sat] = [30.0, -30.0]
    out_lin = _run(lin, ref_lin)
    t_rel = np.arange(n_rel) * dt

    def settle_time(x):
        ok = np.abs(x - 10.0) < 0.2
        first = int(np.argmax(ok))
        assert ok[first] and np.all(ok[first:])
        return t_rel[first]

    for j, sign in enumerate([1.0, -1.0]):
        rel = sign * out[n_sat:, j]
        t_sat = settle_time(rel)
        t_lin = settle_time(sign * out_lin[n_sat:, j])
        assert t_sat < 1.5 * t_lin, (t_sat, t_lin)
        assert np.min(rel) > 10.0 - 0.05


def test_saturation_flag_and_filtered_torque(quiet):
    loop = InnerLoop(quiet, n=1)
    for _ in range(500):
        loop.step(np.array([50.0]))
    assert loop.saturated[0]
    assert loop.tau_filtered_Nm[0] > 33.0
    assert math.isclose(loop.i_out_A[0], 30.0) and math.isclose(loop.tau_out_Nm[0], 33.0)
    assert math.isclose(loop.i_des_A[0], 50.0 / 1.1)
    loop.reset()
    assert not loop.saturated.any() and np.all(loop.tau_out_Nm == 0) and np.all(loop.integral_As == 0)


def test_current_noise_statistics(params):
    loop = InnerLoop(params, n=12, rng=np.random.default_rng(42))
    n_steps = 4000
    d = np.empty((n_steps, 12))
    ref = np.full(12, 5.0)
    prev = loop.i_out_A.copy()
    for k in range(n_steps):
        loop.step(ref)
        d[k] = loop.i_meas_A - prev
        prev[:] = loop.i_out_A
    assert abs(d.std() / params.current_noise_A - 1) < 0.02
    assert abs(d.mean()) < 4 * params.current_noise_A / math.sqrt(d.size)
    # the noise ripples the torque but the mean still tracks
    tau = loop.tau_out_Nm
    assert abs(np.mean(tau) - 5.0) < 0.05
    # reproducible with a seeded generator
    a = InnerLoop(params, n=12, rng=np.random.default_rng(7))
    b = InnerLoop(params, n=12, rng=np.random.default_rng(7))
    for _ in range(10):
        ta = a.step(ref).copy()
        tb = b.step(ref)
    np.testing.assert_array_equal(ta, tb)


def test_tracking_metrics_known_signal():
    t = np.linspace(0, 1, 5001)
    f = 7.0
    ref = 4.0 * np.sin(2 * np.pi * f * t)
    out = 0.8 * 4.0 * np.sin(2 * np.pi * f * t - 0.5) + 0.3
    m = torque_tracking_metrics(t, ref, out, f)
    assert math.isclose(m["gain"], 0.8, rel_tol=1e-9)
    assert math.isclose(m["phase_deg"], -math.degrees(0.5), rel_tol=1e-9)
    np.testing.assert_allclose(m["rms_error_Nm"], np.sqrt(np.mean((out - ref) ** 2)))
    np.testing.assert_allclose(m["max_abs_error_Nm"], np.max(np.abs(out - ref)))
    assert m["residual_rms_Nm"] < 1e-9
    m2 = torque_tracking_metrics(t, np.column_stack([ref, ref]), np.column_stack([out, ref]), f)
    np.testing.assert_allclose(m2["gain"], [0.8, 1.0])
    with pytest.raises(ValueError):
        torque_tracking_metrics(t, ref, out[:-1], f)


def test_step_does_not_allocate(quiet):
    def transient(fn, n=200):
        fn()
        tracemalloc.start()
        try:
            b, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            for _ in range(n):
                fn()
            c, pk = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        return pk - b, c - b

    loop = InnerLoop(quiet)
    ref = np.ones(12)
    noop, _ = transient(lambda: None)
    peak, kept = transient(lambda: loop.step(ref))
    assert kept <= 64
    # one (12,) float temporary = 96 bytes of data + ~112 bytes of array object
    assert peak - noop < 150, (peak, noop)
