"""Properties that are the truth, checked with hypothesis on generated inputs (issue 27).

* the MIT codec: every finite command round-trips within one LSB after clamping (truncation:
  the decoded value is at most one LSB below the clamped one, never above), the codes are
  monotone in the value, and no finite command is ever one of the special frames; replies alike;
* the study statistics: ``mean_ci`` is ``scipy.stats.t.interval`` of the sample mean with the
  standard error ``s / sqrt(n)``; ``verdict_less`` is PASS exactly when the interval's upper
  bound is below 0, FAIL exactly when its lower bound is above 0, and swapping the two
  quantities swaps PASS and FAIL;
* the window and event functions of the metrics against brute-force versions written from their
  docstrings (loops over samples, a regular expression for the oscillation count).

Runs are derandomized (the same examples every run) and have no deadline (no wall-clock
dependence): ``tests/conftest.py`` loads the profile.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from scitdog_cli.analysis import impact as ai
from scitdog_cli.analysis import stats, steps
from scitdog_cli.backends.can import mit

finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


# ------------------------------------------------------------------------------ MIT codec
@st.composite
def ranges(draw):
    """A motor's ranges: lo < hi, span from 0.1 to 1000 in each field."""
    kw = {}
    for k in ("p", "v", "kp", "kd", "t"):
        lo = draw(st.floats(-500, 500, allow_nan=False))
        span = draw(st.floats(0.1, 1000, allow_nan=False))
        kw[k + "_min"], kw[k + "_max"] = lo, lo + span
    return mit.MitRanges(**kw)


FIELDS = (("p", mit.P_BITS), ("v", 12), ("kp", 12), ("kd", 12), ("t", 12))


@given(ranges(), st.tuples(finite, finite, finite, finite, finite))
def test_command_round_trips_within_one_lsb_after_clamping(r, xs):
    got = mit.unpack_command(mit.pack_command(*xs, r), r)
    for (f, bits), x, d in zip(FIELDS, xs, got, strict=True):
        lo, hi = getattr(r, f + "_min"), getattr(r, f + "_max")
        lsb = (hi - lo) / ((1 << bits) - 1)
        top = lo + ((1 << bits) - 1 - mit.SATURATION_MARGIN_LSB) * lsb       # the 2-LSB margin
        c = min(max(x, lo), top)                                              # clamped
        # truncation: c - 1 LSB < d <= c (1e-9 LSB of float slack in (x - lo) * (2^b - 1) / span)
        assert c - lsb * (1 + 1e-9) < d <= c + 1e-9 * lsb, (f, x, c, d)
    assert got == mit.quantize_command(*xs, r)


@given(ranges(), finite, finite, st.sampled_from(FIELDS))
def test_codes_are_monotone_in_the_value(r, a, b, field):
    f, bits = field
    lo, hi = getattr(r, f + "_min"), getattr(r, f + "_max")
    x0, x1 = min(a, b), max(a, b)
    assert mit.float_to_uint(x0, lo, hi, bits) <= mit.float_to_uint(x1, lo, hi, bits)
    i = [k for k, _ in FIELDS].index(f)
    args0, args1 = [0.0] * 5, [0.0] * 5
    args0[i], args1[i] = x0, x1
    c0 = mit.unpack_command_raw(mit.pack_command(*args0, r))[i]
    c1 = mit.unpack_command_raw(mit.pack_command(*args1, r))[i]
    assert c0 <= c1


@given(ranges(), st.tuples(finite, finite, finite, finite, finite))
def test_no_command_is_a_special_frame(r, xs):
    assert not mit.is_special(mit.pack_command(*xs, r))


@given(ranges(), st.sampled_from([0, 1, 2]), st.lists(st.booleans(), min_size=5, max_size=5),
       st.lists(st.floats(0, 1, exclude_max=False), min_size=5, max_size=5))
def test_commands_at_and_near_the_range_ends_are_not_special(r, _k, at_top, frac):
    """The all-ones pattern needs every field at its top code: check the top corner and
    its neighbourhood explicitly (random floats rarely land there)."""
    xs = []
    for (f, _bits), top, u in zip(FIELDS, at_top, frac, strict=True):
        lo, hi = getattr(r, f + "_min"), getattr(r, f + "_max")
        xs.append(hi + 10.0 if top else lo + u * (hi - lo))
    d = mit.pack_command(*xs, r)
    assert not mit.is_special(d) and mit.special_name(d) is None
    if all(at_top):
        assert d == bytes.fromhex("FFFDFFDFFDFFDFFD")


@given(ranges(), st.integers(0, 255), finite, finite, finite,
       st.one_of(st.none(), st.integers(-40, 215)), st.one_of(st.none(), st.integers(0, 255)))
def test_reply_round_trips_within_one_lsb_after_clamping(r, mid, p, v, t, temp, err):
    data = mit.pack_reply(mid, p, v, t, r, temperature=temp, error=err)
    assert len(data) == (6 if temp is None and err is None else 8)
    rep = mit.unpack_reply(data, r)
    assert rep.motor_id == mid
    for (f, bits), x, d in zip(FIELDS[:2] + FIELDS[4:], (p, v, t), (rep.p, rep.v, rep.t), strict=True):
        lo, hi = getattr(r, f + "_min"), getattr(r, f + "_max")
        lsb = (hi - lo) / ((1 << bits) - 1)
        c = min(max(x, lo), hi)
        assert c - lsb * (1 + 1e-9) < d <= c + 1e-9 * lsb, (f, x, d)
    if len(data) == 8:
        assert rep.temperature_C == (temp if temp is not None else -mit.TEMPERATURE_OFFSET_C)
        assert rep.error == (err if err is not None else 0)
    else:
        assert rep.temperature_C is None and rep.error is None


@given(ranges(), st.floats(0.0, 40.0))
def test_bus_voltage_reply_within_one_lsb(r, vb):
    rep = mit.unpack_reply(mit.pack_reply(3, 0.0, 0.0, 0.0, r, bus_voltage=vb), r)
    lsb = 40.0 / 255
    assert vb - lsb * (1 + 1e-9) < rep.bus_voltage_V <= vb + 1e-9
    assert rep.temperature_C is None and rep.error is None


# ---------------------------------------------------------------------------- statistics
samples = st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=30)


@given(samples, st.sampled_from([0.8, 0.9, 0.95, 0.99]))
def test_mean_ci_is_scipy_t_interval(xs, level):
    from scipy import stats as ss

    x = np.asarray(xs)
    sem = float(np.std(x, ddof=1)) / math.sqrt(x.size)
    assume(sem > 1e-9)
    lo, hi = ss.t.interval(level, x.size - 1, loc=float(np.mean(x)), scale=sem)
    iv = stats.mean_ci(xs + [float("nan"), None], level)          # NaN and None are left out
    assert iv.n == x.size and iv.level == level
    assert iv.mean == pytest.approx(float(np.mean(x)), abs=1e-9)
    assert iv.sd == pytest.approx(float(np.std(x, ddof=1)), rel=1e-12)
    assert iv.lo == pytest.approx(lo, rel=1e-9, abs=1e-9) and iv.hi == pytest.approx(hi, rel=1e-9, abs=1e-9)


@st.composite
def intervals(draw):
    a = draw(st.floats(-10, 10, allow_nan=False))
    b = draw(st.floats(-10, 10, allow_nan=False))
    lo, hi = min(a, b), max(a, b)
    mean = draw(st.floats(lo, hi, allow_nan=False))
    return stats.Interval(mean, lo, hi, draw(st.integers(0, 20)), 1.0)


@given(intervals())
def test_verdict_less_pass_exactly_when_upper_bound_below_zero(iv):
    v = stats.verdict_less(iv)
    if iv.n < 2:
        assert v == stats.INCONCLUSIVE
    else:
        assert (v == stats.PASS) == (iv.hi < 0.0)
        assert (v == stats.FAIL) == (iv.lo > 0.0)
        assert (v == stats.INCONCLUSIVE) == (iv.lo <= 0.0 <= iv.hi)


@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=0, max_size=12))
def test_verdict_less_mirror(pairs):
    """(a - b) below 0 with confidence is (b - a) above 0 with confidence: PASS <-> FAIL."""
    a = {i: x for i, (x, _) in enumerate(pairs)}
    b = {i: y for i, (_, y) in enumerate(pairs)}
    mirror = {stats.PASS: stats.FAIL, stats.FAIL: stats.PASS, stats.INCONCLUSIVE: stats.INCONCLUSIVE}
    ab, ba = stats.paired_difference(a, b), stats.paired_difference(b, a)
    assert stats.verdict_less(ba) == mirror[stats.verdict_less(ab)]


@given(intervals(), st.floats(-10, 10, allow_nan=False), st.sampled_from([0.05, 0.1]))
def test_verdict_smaller_by_cases(iv, ref, rel):
    """The docstring's cases, each decided by its own condition (delta = rel |ref|)."""
    v, why = stats.verdict_smaller_by(iv, ref, rel)
    d = rel * abs(ref)
    if iv.n < 2:
        assert (v, why) == (stats.INCONCLUSIVE, "fewer than 2 paired samples")
    elif iv.hi < 0 and iv.mean <= -d:
        assert v == stats.PASS
    elif iv.lo > 0:
        assert (v, why) == (stats.FAIL, "larger")
    elif -d < iv.lo and iv.hi < d:
        assert v == stats.FAIL and why.startswith("no difference beyond")
    else:
        assert v == stats.INCONCLUSIVE
    # a PASS is always a PASS of verdict_less too (practical implies significant)
    if v == stats.PASS:
        assert stats.verdict_less(iv) == stats.PASS


# ------------------------------------------------- window and event functions, brute force
def signal(min_size=2, max_size=60):
    return hnp.arrays(float, st.integers(min_size, max_size), elements=st.integers(-5, 5).map(float))


def times(n):
    return np.arange(n) * 0.01


@given(signal(), st.integers(-3, 70), st.integers(0, 70), st.floats(0.5, 3.0), st.integers(-2, 2))
def test_settling_time_brute_force(x, k0, width, band, final):
    t = times(x.size)
    t0, t1 = k0 * 0.01, (k0 + width) * 0.01
    last = None
    for k in range(x.size):                   # the last sample in [t0, t1) outside final +- band
        if k0 <= k < k0 + width and abs(x[k] - final) > band:
            last = k
    want = 0.0 if last is None else t[last] - t0
    assert ai.settling_time(t, x, t0, band, float(final), t1) == pytest.approx(want, abs=1e-12)


@given(signal(), st.integers(-3, 70), st.integers(0, 70))
def test_peak_in_interval_brute_force(x, k0, width):
    t = times(x.size)
    best = None
    for k in range(max(k0, 0), min(k0 + width, x.size)):
        if best is None or x[k] > x[best]:            # strictly larger: the first of equal maxima
            best = k
    v, tk = ai.peak_in_interval(t, x, k0 * 0.01, (k0 + width) * 0.01)
    if best is None:
        assert math.isnan(v) and math.isnan(tk)
    else:
        assert (v, tk) == (x[best], pytest.approx(t[best]))


@given(signal(), st.integers(0, 70), st.integers(1, 70))
def test_first_trough_after_brute_force(x, k0, width):
    t = times(x.size)
    want = math.nan
    ks = [k for k in range(x.size) if k0 <= k < k0 + width]
    for a in ks:
        if a + 1 in ks and x[a + 1] >= x[a]:
            want = t[a]
            break
    got = ai.first_trough_after(t, x, k0 * 0.01, (k0 + width) * 0.01)
    assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want)


@given(signal(), st.integers(-3, 70), st.integers(0, 70), st.integers(-3, 3))
def test_rms_about_brute_force(x, k0, width, ref):
    t = times(x.size)
    d = [(x[k] - ref) ** 2 for k in range(x.size) if k0 <= k < k0 + width]
    got = ai.rms_about(t, x, float(ref), k0 * 0.01, (k0 + width) * 0.01)
    if not d:
        assert math.isnan(got)
    else:
        assert got == pytest.approx(math.sqrt(sum(d) / len(d)))


@given(signal(), st.integers(-3, 70), st.integers(0, 70), st.integers(-2, 2), st.integers(1, 3))
def test_band_excursions_brute_force(x, k0, width, ref, band):
    """Each oscillation is a stretch below the reference followed (through the band) by a sample
    above ref + band: the non-overlapping matches of ``L+M*H`` in the signal's symbols."""
    t = times(x.size)
    sym = "".join("L" if v < ref else "H" if v > ref + band else "M"
                  for k, v in enumerate(x) if k0 <= k < k0 + width)
    want = len(re.findall(r"L+M*H", sym))
    assert ai.band_excursions(t, x, float(ref), float(band), k0 * 0.01, (k0 + width) * 0.01) == want


@given(signal(), st.integers(-3, 70), st.integers(0, 70), st.integers(-3, 3))
def test_max_in_interval_and_window_peak_mean_brute_force(x, k0, width, ref):
    t = times(x.size)
    sel = [x[k] for k in range(x.size) if k0 <= k < k0 + width]
    m = ai.max_in_interval(t, x, k0 * 0.01, (k0 + width) * 0.01)
    p, mean = ai.window_peak_mean(t, x, k0 * 0.01, width * 0.01)
    dev = ai.max_abs_deviation(t, x, float(ref), k0 * 0.01, width * 0.01)
    if sel:
        assert m == max(sel) and p == max(sel)
        assert mean == pytest.approx(sum(sel) / len(sel))
        assert dev == max(abs(v - ref) for v in sel)
    else:
        assert math.isnan(m) and math.isnan(p) and math.isnan(mean) and math.isnan(dev)


@given(hnp.arrays(bool, st.tuples(st.integers(1, 40), st.integers(1, 4))))
def test_contacts_brute_force(c):
    """Every run of True that starts after a False sample, per leg; ordered by (start, leg)."""
    want = []
    n = c.shape[0]
    for leg in range(c.shape[1]):
        k = 1
        while k < n:
            if c[k, leg] and not c[k - 1, leg]:
                e = k
                while e < n and c[e, leg]:
                    e += 1
                want.append((k, leg, e, e < n))
                k = e
            else:
                k += 1
    got = [(x.i0, x.leg, x.i1, x.complete) for x in steps.contacts(c)]
    assert got == sorted(want)


@given(signal(min_size=2, max_size=40), st.integers(-3, 45), st.integers(-3, 3), st.integers(0, 3))
def test_recovery_time_brute_force(x, k0, lo, width):
    t = times(x.size)
    hi = lo + width
    last = None
    for k in range(x.size):
        if k >= k0 and not (lo <= x[k] <= hi):
            last = k
    if last is None:
        want = 0.0
    elif last + 1 >= x.size:
        want = math.nan
    else:
        want = t[last + 1] - k0 * 0.01
    got = steps.recovery_time(t, x, k0 * 0.01, float(lo), float(hi))
    assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, abs=1e-12)


@given(signal(min_size=3, max_size=40), st.lists(st.integers(0, 40), min_size=0, max_size=6))
def test_stride_oscillation_brute_force(x, bounds):
    b = sorted(set(k for k in bounds if k <= x.size))
    want = [max(x[b[j]:b[j + 1]]) - min(x[b[j]:b[j + 1]]) for j in range(len(b) - 1)]
    np.testing.assert_array_equal(steps.stride_oscillation(x, np.array(b, dtype=int)), want)


@given(st.integers(1, 8), st.floats(0.5, 3.0), st.floats(0.5, 3.0), st.integers(0, 30),
       hnp.arrays(float, st.integers(5, 60), elements=st.integers(-100, 100).map(lambda v: v * 1e-4)),
       hnp.arrays(float, 60, elements=st.integers(0, 30).map(lambda v: v * 0.1)))
def test_settle_detector_brute_force(n, v_max, w_max, k_min, dz, w):
    """Settled at tick k exactly when k >= n (a full window), |com_k - com_{k-n}| / (n dt) <
    v_max, every joint speed over ticks k-n..k below w_max, and t_k >= min_time_s."""
    dt = 0.001
    det = ai.SettleDetector(dt, n * dt, v_max, w_max, min_time_s=k_min * dt, dim=1)
    assert det.n == n and det.window_s == pytest.approx(n * dt)
    z = np.cumsum(dz)
    for k in range(z.size):
        want = (k >= n and abs(z[k] - z[k - n]) / (n * dt) < v_max and max(abs(w[k - n:k + 1])) < w_max
                and k >= k_min)
        assert det.update(k * dt, np.array([z[k]]), np.array([w[k], -0.5 * w[k]])) == want, k


# ------------------------------------------------ attitude and kinematic height against scipy
quats = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(v * v for v in q) > 0.05)


def _unit(q):
    q = np.asarray(q, float)
    return q / np.linalg.norm(q)


@given(st.lists(quats, min_size=1, max_size=8))
def test_roll_pitch_are_scipys_zyx_euler_angles(qs):
    from scipy.spatial.transform import Rotation

    q = np.array([_unit(x) for x in qs])                              # (w, x, y, z)
    w, x, y, z = q.T
    assume(np.all(np.abs(2 * (w * y - z * x)) < 0.99))                # away from gimbal lock (+-82 deg)
    yaw_pitch_roll = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")
    roll, pitch = ai.roll_pitch(q)
    # roll in (-pi, pi]: +pi and -pi are the same angle (compare on the circle)
    np.testing.assert_allclose(np.angle(np.exp(1j * (roll - yaw_pitch_roll[:, 2]))), 0.0, atol=1e-9)
    np.testing.assert_allclose(pitch, yaw_pitch_roll[:, 1], atol=1e-9)


def test_roll_pitch_at_gimbal_lock_is_plus_minus_half_pi():
    # pitch +-90 deg: 2 (w y - z x) = 2 sin^2(45 deg) rounds to 1 + 2e-16: clipped, not NaN
    s = math.sin(math.pi / 4)
    _, pitch = ai.roll_pitch(np.array([[s, 0, s, 0], [s, 0, -s, 0]]))
    np.testing.assert_allclose(pitch, [math.pi / 2, -math.pi / 2])


@given(st.lists(quats, min_size=1, max_size=5), st.data())
def test_kinematic_height_is_minus_the_mean_world_z_of_the_stance_feet(qs, data):
    from scipy.spatial.transform import Rotation

    n = len(qs)
    q = np.array([_unit(x) for x in qs])
    feet = data.draw(hnp.arrays(float, (n, 4, 3), elements=st.floats(-0.4, 0.4)))
    contact = data.draw(hnp.arrays(bool, (n, 4)))
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()            # body -> world
    h = ai.kinematic_height(feet.reshape(n, 12), q, contact)
    for k in range(n):
        zs = [(R[k] @ feet[k, leg])[2] for leg in range(4) if contact[k, leg]]
        if zs:
            assert h[k] == pytest.approx(-sum(zs) / len(zs), abs=1e-12)
        else:
            assert math.isnan(h[k])


# ------------------------------------------------------------------- take-off and landing
@given(hnp.arrays(bool, st.tuples(st.integers(2, 40), st.just(4)), elements=st.booleans()),
       st.integers(0, 40), st.integers(0, 6))
def test_find_landing_brute_force(c, k_push, min_flight_ticks):
    """The module docstring's events, found by walking the samples (1 ms ticks): take-off is the
    first sample of the first run of all-off samples at or after the push start lasting at
    least min_flight (to the next foot down, or to the end of the log); each leg touches down at
    its first contact sample after it; all down is the first sample after it with every foot on."""
    n = c.shape[0]
    dt = 1e-3
    t = np.arange(n) * dt
    off = [k >= k_push and not c[k].any() for k in range(n)]
    k0 = None
    k = 0
    while k < n:
        if off[k]:
            e = k
            while e < n and off[e]:
                e += 1
            dur = math.inf if e == n else (e - k) * dt
            if dur >= min_flight_ticks * dt - 1e-12:
                k0 = k
                break
            k = e
        else:
            k += 1
    land = ai.find_landing(t, c, k_push * dt, min_flight_ticks * dt)
    if k0 is None:
        assert land.flight is False and math.isnan(land.t_takeoff_s) and land.i_first_touch == -1
        return
    assert land.flight is True and land.t_takeoff_s == t[k0]
    td = [next((t[j] for j in range(k0 + 1, n) if c[j, leg]), math.nan) for leg in range(4)]
    np.testing.assert_array_equal(land.t_touchdown_s, td)
    first = min((j for j in range(k0 + 1, n) if c[j].any()), default=None)
    assert land.i_first_touch == (-1 if first is None else first)
    assert (math.isnan(land.t_first_touch_s) if first is None else land.t_first_touch_s == t[first])
    alld = next((t[j] for j in range(k0 + 1, n) if c[j].all()), math.nan)
    assert (math.isnan(land.t_all_down_s) and math.isnan(alld)) or land.t_all_down_s == alld
    spread = max(td) - min(td) if all(math.isfinite(x) for x in td) else math.nan
    assert (math.isnan(land.stagger_s) and math.isnan(spread)) or land.stagger_s == pytest.approx(spread)


@given(st.floats(-3, 3), st.floats(0.05, 2.0), st.integers(0, 60), st.integers(1, 8), st.floats(1.0, 20.0))
def test_touchdown_speed_is_exact_on_a_parabola(v0, z0, i_touch, n_before, g):
    """Ballistic z = z0 + v0 t - g t^2 / 2 on 1 ms ticks: the downward speed at the touch
    sample is g t_touch - v0 whenever n_before + 1 samples precede it, NaN otherwise."""
    t = np.arange(80) * 1e-3
    z = z0 + v0 * t - 0.5 * g * t ** 2
    got = ai.touchdown_speed(t, z, i_touch, g, n_before)
    if i_touch - 1 - n_before < 0:
        assert math.isnan(got)
    else:
        assert got == pytest.approx(g * t[i_touch] - v0, abs=1e-9)
