"""The landing protocols' kernels (experiments/protocol.py) on hand-built inputs.

push_force: the world-vertical push of each stance leg turned into the body frame, checked
against ``R.T @ (0, 0, -s_i (F + W))`` worked out here (a trunk rolled by a known angle) and
the half-sine's value at hand-picked instants. impact_after: a hand-written contact sequence
(stand, push, all off, touch, all down) gives the flight and the impact at the ticks named
here, and the end of the run at the landing window after the first touch.
"""
import math

import numpy as np

from scitdog_cli.experiments import protocol as P


def _tf(t0=0.1, T=0.2, peak=100.0, w_body=20.0, rect=False, shares=(0.1, 0.2, 0.3, 0.4)):
    TF = np.zeros(P.TF_SIZE)
    TF[P.TF_T0], TF[P.TF_T], TF[P.TF_PEAK], TF[P.TF_WBODY], TF[P.TF_RECT] = t0, T, peak, w_body, float(rect)
    TF[P.TF_SHARE:P.TF_SHARE + 4] = shares
    return TF


def _roll(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_push_force_is_each_stance_legs_share_in_the_body_frame():
    R = _roll(0.3)
    contact = np.array([True, False, True, True])
    f = np.full((4, 3), 7.0)
    TF = _tf()
    P.push_force(TF, 0.2, contact, R, f)            # mid-push: sin(pi/2) = 1, F = 100 N
    assert TF[P.TF_FNOW] == 100.0
    for leg, s in enumerate((0.1, 0.2, 0.3, 0.4)):
        want = R.T @ np.array([0.0, 0.0, -s * (100.0 + 20.0)]) if contact[leg] else np.zeros(3)
        np.testing.assert_allclose(f[leg], want, rtol=1e-15, atol=1e-15)
    # a quarter of the way in: sin(pi/4)
    P.push_force(TF, 0.15, contact, np.eye(3), f)
    assert math.isclose(TF[P.TF_FNOW], 100.0 * math.sqrt(0.5), rel_tol=1e-15)
    assert math.isclose(f[0, 2], -0.1 * (100.0 * math.sqrt(0.5) + 20.0), rel_tol=1e-15)


def test_push_force_before_after_and_without_contact():
    TF = _tf(t0=math.inf)                # not started: the stand's quarter of W_ff per stance leg
    f = np.zeros((4, 3))
    P.push_force(TF, 0.5, np.ones(4, dtype=bool), np.eye(3), f)
    np.testing.assert_array_equal(f[:, 2], -5.0)
    assert TF[P.TF_FNOW] == 0.0
    TF = _tf()
    P.push_force(TF, 0.31, np.ones(4, dtype=bool), np.eye(3), f)      # after t0 + T: the profile is over
    assert TF[P.TF_FNOW] == 0.0
    np.testing.assert_allclose(f[:, 2], [-2.0, -4.0, -6.0, -8.0])     # the shares of W_ff only
    f[:] = 3.0
    P.push_force(_tf(), 0.2, np.zeros(4, dtype=bool), np.eye(3), f)   # no foot down: nothing
    np.testing.assert_array_equal(f, 0.0)
    P.push_force(_tf(rect=True), 0.11, np.ones(4, dtype=bool), np.eye(3), f)
    np.testing.assert_allclose(f[:, 2], [-12.0, -24.0, -36.0, -48.0])  # rect: the full peak at once


def _h(t0=1.0, T=0.2, after_push=2.5, after_touch=1.25, dt=0.001):
    H = np.zeros(P.H_SIZE)
    H[P.H_TPUSH0], H[P.H_TTOUCH] = t0, math.inf
    H[P.H_T], H[P.H_AFTER_PUSH], H[P.H_AFTER_TOUCH], H[P.H_DT] = T, after_push, after_touch, dt
    return H


def test_impact_after_reports_the_flight_and_the_impact_once():
    H = _h()
    down, off = np.ones(4, dtype=bool), np.zeros(4, dtype=bool)
    one = np.array([True, False, False, False])
    seq = ([(0.5, off)] + [(1.0 + 0.01 * i, down) for i in range(10)] + [(1.12, off), (1.13, off), (1.3, one)]
           + [(1.35, down), (1.36, down)])
    assert P.impact_after(H, *seq[0]) == 0 and H[P.H_AIR] == 0.0     # before the push: nothing, even all off
    events = [(t, P.impact_after(H, t, c)) for t, c in seq[1:]]
    flights = [t for t, e in events if e & P.E_FLIGHT]
    impacts = [t for t, e in events if e & P.E_IMPACT]
    assert flights == [1.12] and impacts == [1.35]
    assert H[P.H_TTOUCH] == 1.3 and H[P.H_IMPACT] == 1.0 and H[P.H_DONE] == 0.0
    # the end: the landing window after the first touch (1.3 + 1.25), one tick early by dt
    assert P.impact_after(H, 2.548, down) == 0 and H[P.H_DONE] == 0.0
    P.impact_after(H, 2.549, down)
    assert H[P.H_DONE] == 1.0


def test_impact_before_events_each_once_at_their_instants():
    H = _h(t0=1.0, T=0.2)
    assert P.impact_before_events(H, 0.999) == 0
    assert P.impact_before_events(H, 1.0) == P.E_PUSH_START
    H[P.H_LOG_START] = 1.0
    assert P.impact_before_events(H, 1.1) == 0
    assert P.impact_before_events(H, 1.2) == P.E_PUSH_END
    H[P.H_LOG_END] = 1.0
    assert P.impact_before_events(H, 5.0) == 0
