"""Impact-event detection and the impact metrics' building blocks (paper Sec. 4.C, Figs. 9-11).

All functions work on arrays sampled on one time vector ``t`` (s, increasing):

* ``contact``: ``(N, 4)`` booleans, one column per leg (FL, FR, RL, RR);
* per-leg loads: ``(N, 4)`` (e.g. |wire torque| = knee load, Nm);
* heights: ``(N,)`` (m).

Definitions (the metrics' docstrings in ``experiments/impact.py`` refer to these):

* **take-off**: the start of the first all-feet-off interval at or after the push start that
  lasts at least ``min_flight_s`` (contact chatter while the legs push, a 1-2 ms all-off
  flicker, is not a flight). A run without one has no flight phase (``flight = False``) and
  no landing.
* **touchdown of leg i**: the first sample after take-off at which leg i is in contact.
* **first touch / all down**: the earliest touchdown; the first sample after take-off at which
  all four feet are in contact at once (the paper's impact start, "when all four feet touch the
  ground").
* **touchdown stagger**: latest minus earliest of the four touchdowns.
* **window** ``[t0, t0 + w)``: the samples with ``t0 <= t < t0 + w`` (empty if ``t0`` is NaN).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from .settle import SettleDetector as SettleDetector  # re-exported: the protocols import it from here

NAN = float("nan")


def roll_pitch(quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll (about x) and pitch (about y) of unit quaternions ``(N, 4)`` (w, x, y, z), Z-Y-X Euler."""
    q = np.asarray(quat_wxyz, float).reshape(-1, 4)
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch


@dataclass
class Landing:
    """The flight and landing events of one jump (times in s; NaN where an event did not happen)."""

    flight: bool
    t_takeoff_s: float = NAN
    t_touchdown_s: np.ndarray = field(default_factory=lambda: np.full(4, NAN))
    t_first_touch_s: float = NAN
    t_all_down_s: float = NAN
    i_first_touch: int = -1          # sample index of the first touch (-1: none)

    @property
    def stagger_s(self) -> float:
        """Latest minus earliest touchdown of the four feet (NaN unless all four touched down)."""
        td = self.t_touchdown_s
        return float(np.max(td) - np.min(td)) if np.all(np.isfinite(td)) else NAN


def find_landing(t: np.ndarray, contact: np.ndarray, t_push_start_s: float,
                 min_flight_s: float = 0.02) -> Landing:
    """Take-off, per-leg touchdowns, first touch and all-down (module docstring definitions)."""
    t = np.asarray(t, float).ravel()
    c = np.asarray(contact).reshape(t.size, -1).astype(bool)
    air = (t >= t_push_start_s - 1e-12) & ~c.any(axis=1)
    k0 = -1
    i = 0
    idx = np.nonzero(air)[0]
    while i < idx.size:             # runs of consecutive all-off samples
        j = i
        while j + 1 < idx.size and idx[j + 1] == idx[j] + 1:
            j += 1
        end = idx[j] + 1            # first sample after the run (a foot back down), or len(t)
        t_end = t[end] if end < t.size else np.inf
        if t_end - t[idx[i]] >= min_flight_s - 1e-12:
            k0 = int(idx[i])
            break
        i = j + 1
    if k0 < 0:
        return Landing(False)
    out = Landing(True, t_takeoff_s=float(t[k0]))
    td = np.full(c.shape[1], NAN)
    idx = np.full(c.shape[1], -1)
    for leg in range(c.shape[1]):
        hit = np.nonzero(c[k0 + 1:, leg])[0]
        if hit.size:
            idx[leg] = k0 + 1 + int(hit[0])
            td[leg] = t[idx[leg]]
    out.t_touchdown_s = td
    if np.any(idx >= 0):
        i1 = int(np.min(idx[idx >= 0]))
        out.i_first_touch = i1
        out.t_first_touch_s = float(t[i1])
    down = np.nonzero(c[k0 + 1:].all(axis=1))[0]
    if down.size:
        out.t_all_down_s = float(t[k0 + 1 + int(down[0])])
    return out


def window_mask(t: np.ndarray, t0: float, width_s: float) -> np.ndarray:
    """Samples in ``[t0, t0 + width_s)``; all False when ``t0`` is NaN."""
    t = np.asarray(t, float).ravel()
    if not np.isfinite(t0):
        return np.zeros(t.size, dtype=bool)
    return (t >= t0 - 1e-12) & (t < t0 + width_s - 1e-12)


def window_peak_mean(t: np.ndarray, x: np.ndarray, t0: float, width_s: float) -> tuple[float, float]:
    """Largest value and time mean of ``x`` (1-D) over the window ``[t0, t0 + width_s)``."""
    m = window_mask(t, t0, width_s)
    if not m.any():
        return NAN, NAN
    xs = np.asarray(x, float).ravel()[m]
    return float(np.max(xs)), float(np.mean(xs))


def per_leg_aligned(t: np.ndarray, load: np.ndarray, t_touchdown_s: np.ndarray,
                    width_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Peak and mean of each leg's load over its own window ``[touchdown_i, touchdown_i + w)``."""
    load = np.asarray(load, float)
    n = load.shape[1]
    peak, mean = np.full(n, NAN), np.full(n, NAN)
    for leg in range(n):
        peak[leg], mean[leg] = window_peak_mean(t, load[:, leg], float(t_touchdown_s[leg]), width_s)
    return peak, mean


def max_abs_deviation(t: np.ndarray, x: np.ndarray, x_ref: float, t0: float, width_s: float) -> float:
    """``max |x - x_ref|`` over the window (NaN if the window or ``x_ref`` is empty/NaN)."""
    m = window_mask(t, t0, width_s) & np.isfinite(np.asarray(x, float).ravel())
    if not m.any() or not np.isfinite(x_ref):
        return NAN
    return float(np.max(np.abs(np.asarray(x, float).ravel()[m] - x_ref)))


def max_in_interval(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> float:
    """Largest value of ``x`` (any shape ``(N, ...)``) over ``t0 <= t < t1`` (NaN if empty)."""
    t = np.asarray(t, float).ravel()
    if not (np.isfinite(t0) and np.isfinite(t1)):
        return NAN
    m = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
    return float(np.max(np.asarray(x, float)[m])) if m.any() else NAN


def kinematic_height(foot_body_m: np.ndarray, imu_quat_wxyz: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Trunk height above the stance feet as the robot estimates it (paper: "the COM position is
    estimated through the leg kinematics").

    ``foot_body_m``: ``(N, 4, 3)`` (or ``(N, 12)``) foot positions relative to the hips in the
    trunk frame, from the motor-side encoders; ``imu_quat_wxyz``: ``(N, 4)`` trunk attitude.
    Each stance foot's position is rotated to the world frame; the height is minus the mean
    world-z of the stance feet. NaN where no foot is in contact.
    """
    x = np.asarray(foot_body_m, float).reshape(-1, 4, 3)
    q = np.asarray(imu_quat_wxyz, float).reshape(-1, 4)
    w, a, b, c = q.T
    # third row of R(q): world z of a body-frame vector
    r20, r21, r22 = 2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)
    z = r20[:, None] * x[..., 0] + r21[:, None] * x[..., 1] + r22[:, None] * x[..., 2]
    con = np.asarray(contact).reshape(-1, 4).astype(bool)
    n = con.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = -(np.where(con, z, 0.0).sum(axis=1)) / n
    h[n == 0] = np.nan
    return h


def settling_time(t: np.ndarray, x: np.ndarray, t0: float, band: float, x_final: float,
                  t1: float = math.inf) -> float:
    """Time from ``t0`` to the last sample in ``[t0, t1)`` outside ``x_final +- band`` (0 if none).

    A signal still outside the band at ``t1`` has settling time ``t_last - t0`` (at most ``t1 -
    t0``: "not settled within the window" reads as the window's length)."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not (np.isfinite(t0) and np.isfinite(x_final)):
        return NAN
    out = np.nonzero((t >= t0 - 1e-12) & (t < t1 - 1e-12) & (np.abs(x - x_final) > band))[0]
    return float(t[out[-1]] - t0) if out.size else 0.0


# ------------------------------------------------------------------ landing mitigation
def peak_in_interval(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> tuple[float, float]:
    """``(value, time)`` of the largest sample of ``x`` (1-D) in ``[t0, t1)`` (NaN, NaN if empty);
    the first of equal maxima."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not (np.isfinite(t0) and np.isfinite(t1)):
        return NAN, NAN
    idx = np.nonzero((t >= t0 - 1e-12) & (t < t1 - 1e-12) & np.isfinite(x))[0]
    if not idx.size:
        return NAN, NAN
    k = int(idx[np.argmax(x[idx])])
    return float(x[k]), float(t[k])


def first_trough_after(t: np.ndarray, x: np.ndarray, t0: float, t1: float = math.inf) -> float:
    """Time of the first local minimum of ``x`` at or after ``t0`` (and before ``t1``): the first
    sample ``k`` whose successor is not lower (``x[k+1] >= x[k]``); NaN if ``x`` falls to the end.

    The impact metrics use it for the end of the first, inertial load spike: the trough between
    it and what follows (ringing, the compliance phase's hump)."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not np.isfinite(t0):
        return NAN
    idx = np.nonzero((t >= t0 - 1e-12) & (t < t1 - 1e-12))[0]
    for a, b in itertools.pairwise(idx):
        if x[b] >= x[a]:
            return float(t[a])
    return NAN


def rms_about(t: np.ndarray, x: np.ndarray, ref: float, t0: float, t1: float) -> float:
    """Root mean square of ``x - ref`` over the samples in ``[t0, t1)`` (NaN if none)."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not (np.isfinite(t0) and np.isfinite(t1) and np.isfinite(ref)):
        return NAN
    m = (t >= t0 - 1e-12) & (t < t1 - 1e-12) & np.isfinite(x)
    if not m.any():
        return NAN
    d = x[m] - ref
    return float(np.sqrt(np.mean(d * d)))


def band_excursions(t: np.ndarray, x: np.ndarray, ref: float, band: float, t0: float, t1: float) -> int:
    """Oscillations of ``x`` above ``ref + band`` in ``[t0, t1)``: the number of upward crossings of
    ``ref + band`` that follow a sample below ``ref`` (hysteresis: a wiggle inside the band, or
    noise around its edge, is not an oscillation). A signal that starts above the band counts
    only once it has fallen below ``ref`` and risen again."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not (np.isfinite(t0) and np.isfinite(t1) and np.isfinite(ref)):
        return 0
    xs = x[(t >= t0 - 1e-12) & (t < t1 - 1e-12)]
    n, armed = 0, False
    for v in xs:
        if v < ref:
            armed = True
        elif armed and v > ref + band:
            n += 1
            armed = False
    return n


def touchdown_speed(t: np.ndarray, z: np.ndarray, i_touch: int, g_mps2: float, n_before: int = 5) -> float:
    """Downward vertical COM speed at the first touch (m/s, > 0 when falling), from the free flight
    before it: over the ``n_before`` samples ending at ``k = i_touch - 1`` (the last sample in
    the air) the COM moves ballistically, so its speed at ``t_k`` is the mean speed over the
    interval minus ``g dt / 2`` (exact for a parabola), carried ballistically on to the touch
    sample's time ``t[i_touch]``. NaN if there are too few samples."""
    t = np.asarray(t, float).ravel()
    z = np.asarray(z, float).ravel()
    k = int(i_touch) - 1
    j = k - int(n_before)
    if i_touch < 0 or j < 0 or i_touch >= t.size or not (np.isfinite(z[j]) and np.isfinite(z[k])):
        return NAN
    dt = float(t[k] - t[j])
    v_k = float(z[k] - z[j]) / dt - g_mps2 * dt / 2.0        # upward positive, at t_k
    return -(v_k - g_mps2 * float(t[i_touch] - t[k]))


