"""Per-step locomotion metrics on plain arrays (the gait and terrain experiments' building blocks).

All functions work on signals sampled on one increasing time vector ``t`` (s):

* ``contact``: ``(N, 4)`` booleans (FL, FR, RL, RR), e.g. the simulator's true contact;
* per-leg loads ``(N, 4)`` (|wire torque| = knee load, Nm);
* foot positions in the world ``(N, 4, 3)`` (or ``(N, 12)``), m.

Definitions (the experiment types' metric docstrings refer to these):

* **contact** (stance) of leg i: a maximal run of consecutive samples with leg i in contact that
  starts with a **touchdown** (a sample in contact whose previous sample was not; a foot already
  down at the first sample has no touchdown and that run is not a contact). ``i0`` is the first
  sample of the run, ``i1`` one past its last (``i1 = N`` if it lasts to the end; then
  ``complete`` is False: the lift-off was not seen).
* **load peak / impulse** over a contact: ``max load[i0:i1]`` and the trapezoidal integral of
  the load over ``t[i0] .. t[i1 - 1]`` (N m s).
* **touchdown foot speed**: ``|p[i0] - p[i0 - 1]| / (t[i0] - t[i0 - 1])``, the foot's speed over
  the last sample interval before it touched (the 3-D speed, m/s).
* **slip**: the horizontal (x, y) distance between the foot's position at touchdown and at
  the last sample of the contact (m); only complete contacts.
* **stride**: the interval between consecutive touchdowns of one reference leg; the
  **oscillation** of a signal over a stride is its peak-to-peak (max - min) over
  ``t[k_j] <= t < t[k_{j+1}]``.
* **distribution**: median, 95th percentile (numpy's linear interpolation) and max of a set.
* **cost of transport**: ``E / (m g d)`` with ``E`` the electrical energy of the motors,
  :func:`electrical_power_W`, and ``d`` the horizontal distance travelled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NAN = float("nan")


@dataclass(frozen=True)
class Contact:
    """One stance of one foot: leg index, first sample ``i0``, one past the last ``i1``."""

    leg: int
    i0: int
    i1: int
    complete: bool


def contacts(contact: np.ndarray, t: np.ndarray | None = None, merge_gap_s: float = 0.0) -> list[Contact]:
    """Every contact (module docstring) of every leg, ordered by touchdown sample, then leg.

    ``merge_gap_s`` > 0 (needs ``t``): a foot that bounces (leaves the ground for less than
    ``merge_gap_s``: ``t[next touchdown] - t[lift-off] < merge_gap_s``, lift-off = the first
    sample off) is still in the same contact: the runs are joined, the gap included."""
    c = np.asarray(contact).astype(bool)
    c = c.reshape(c.shape[0], -1)
    n = c.shape[0]
    if merge_gap_s > 0 and t is None:
        raise ValueError("contacts: merge_gap_s needs the time vector t")
    tt = None if t is None else np.asarray(t, float).ravel()
    out: list[Contact] = []
    for leg in range(c.shape[1]):
        x = c[:, leg].astype(np.int8)
        d = np.diff(x)
        starts = np.nonzero(d == 1)[0] + 1
        ends = np.nonzero(d == -1)[0] + 1
        runs: list[list] = []
        for s in starts:
            later = ends[ends > s]
            e = int(later[0]) if later.size else n
            if runs and merge_gap_s > 0 and tt is not None and runs[-1][1] < n and tt[s] - tt[runs[-1][1]] < merge_gap_s - 1e-12:
                runs[-1][1], runs[-1][2] = e, bool(later.size)
            else:
                runs.append([int(s), e, bool(later.size)])
        out.extend(Contact(leg, a, b, done) for a, b, done in runs)
    out.sort(key=lambda k: (k.i0, k.leg))
    return out


def contact_peak_impulse(t: np.ndarray, load: np.ndarray, cs: list[Contact]) -> tuple[np.ndarray, np.ndarray]:
    """Peak and impulse (trapezoid) of each contact's own leg's load; arrays of ``len(cs)``."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(load, float).reshape(t.size, -1)
    peak, imp = np.full(len(cs), NAN), np.full(len(cs), NAN)
    for k, c in enumerate(cs):
        seg = x[c.i0:c.i1, c.leg]
        peak[k] = float(np.max(seg))
        ts = t[c.i0:c.i1]
        imp[k] = float(np.sum(0.5 * (seg[1:] + seg[:-1]) * np.diff(ts))) if seg.size > 1 else 0.0
    return peak, imp


def touchdown_speed(t: np.ndarray, foot_pos: np.ndarray, cs: list[Contact]) -> np.ndarray:
    """The foot's 3-D speed over the sample interval just before each touchdown (m/s)."""
    t = np.asarray(t, float).ravel()
    p = np.asarray(foot_pos, float).reshape(t.size, -1, 3)
    out = np.full(len(cs), NAN)
    for k, c in enumerate(cs):
        if c.i0 >= 1:
            out[k] = float(np.linalg.norm(p[c.i0, c.leg] - p[c.i0 - 1, c.leg]) / (t[c.i0] - t[c.i0 - 1]))
    return out


def slip(foot_pos: np.ndarray, cs: list[Contact]) -> np.ndarray:
    """Horizontal distance from touchdown to the contact's last sample, per complete contact (m;
    NaN for a contact still on at the end)."""
    p = np.asarray(foot_pos, float)
    p = p.reshape(p.shape[0], -1, 3)
    out = np.full(len(cs), NAN)
    for k, c in enumerate(cs):
        if c.complete:
            out[k] = float(np.linalg.norm(p[c.i1 - 1, c.leg, :2] - p[c.i0, c.leg, :2]))
    return out


def strides(cs: list[Contact], leg: int) -> np.ndarray:
    """Touchdown sample indices of ``leg`` (the stride boundaries), increasing."""
    return np.array([c.i0 for c in cs if c.leg == leg], dtype=np.intp)


def stride_oscillation(x: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Peak-to-peak of ``x`` (1-D) over each stride ``[bounds[j], bounds[j+1])``."""
    x = np.asarray(x, float).ravel()
    b = np.asarray(bounds, dtype=np.intp)
    return np.array([float(np.ptp(x[b[j]:b[j + 1]])) for j in range(b.size - 1) if b[j + 1] > b[j]])


def distribution(values) -> dict[str, float]:
    """``{'median', 'p95', 'max', 'n'}`` of the finite values (NaN statistics if none)."""
    v = np.asarray(values, float).ravel()
    v = v[np.isfinite(v)]
    if not v.size:
        return {"median": NAN, "p95": NAN, "max": NAN, "n": 0.0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95.0)), "max": float(np.max(v)),
            "n": float(v.size)}


def mean_speed(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> float:
    """Mean speed of position ``x`` (1-D) over ``[t0, t1]``: (x at the last sample <= t1 - x at the
    first sample >= t0) / their time difference (NaN if fewer than two samples)."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    sel = np.nonzero((t >= t0 - 1e-12) & (t <= t1 + 1e-12))[0]
    if sel.size < 2:
        return NAN
    a, b = sel[0], sel[-1]
    return float((x[b] - x[a]) / (t[b] - t[a]))


def electrical_power_W(current_A: np.ndarray, omega_radps: np.ndarray, R_ohm: float, K_I_NmPerA: float,
                       regeneration: bool = False) -> np.ndarray:
    """Electrical power drawn by all motors per sample (W), from the winding model of
    :mod:`scitdog_cli.model.motor_electrics` (``L di/dt = v - R i - K_I omega``): per motor
    ``P = v i = R i^2 + K_I omega i + d/dt(L i^2 / 2)``; the inductive term stores and returns
    energy and is left out. ``regeneration`` False: a motor whose power is negative (braking)
    returns nothing to the bus (its power counts as 0); True: the bus takes it back.
    ``current_A``, ``omega_radps``: ``(N, n_motors)``, at the gearbox output."""
    i = np.asarray(current_A, float)
    w = np.asarray(omega_radps, float)
    p = R_ohm * i * i + K_I_NmPerA * w * i
    if not regeneration:
        p = np.maximum(p, 0.0)
    return p.reshape(p.shape[0], -1).sum(axis=1)


def energy_J(t: np.ndarray, power_W: np.ndarray, t0: float = -np.inf, t1: float = np.inf) -> float:
    """Trapezoidal integral of ``power_W`` over the samples in ``[t0, t1]`` (J)."""
    t = np.asarray(t, float).ravel()
    p = np.asarray(power_W, float).ravel()
    m = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    ts, ps = t[m], p[m]
    return float(np.sum(0.5 * (ps[1:] + ps[:-1]) * np.diff(ts))) if ts.size > 1 else NAN


def cost_of_transport(energy: float, mass_kg: float, g_mps2: float, distance_m: float) -> float:
    """``E / (m g d)`` (dimensionless); NaN unless the distance is positive."""
    return float(energy / (mass_kg * g_mps2 * distance_m)) if distance_m > 0 and np.isfinite(energy) else NAN


def recovery_time(t: np.ndarray, x: np.ndarray, t0: float, lo: float, hi: float) -> float:
    """Time from ``t0`` to the end of the last excursion of ``x`` outside ``[lo, hi]`` after
    ``t0``: the first sample back inside after it, minus ``t0`` (0 if ``x`` never leaves the
    band; NaN if it is still outside at the last sample: not recovered, or if ``t0`` is NaN)."""
    t = np.asarray(t, float).ravel()
    x = np.asarray(x, float).ravel()
    if not np.isfinite(t0):
        return NAN
    after = t >= t0 - 1e-12
    out = np.nonzero(after & ((x < lo) | (x > hi)))[0]
    if not out.size:
        return 0.0
    k = int(out[-1]) + 1
    return float(t[k] - t0) if k < t.size else NAN
