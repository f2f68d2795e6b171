"""The landing protocols' per-tick rules as compiled kernels (issue 25): the impact push and
the stance weight support (the task force through the feed-forward path, paper Sec. 4.C) and
the impact protocol's events. :mod:`scitdog_cli.experiments.impact` calls them tick by tick
from Python; a compiled run segment (:mod:`scitdog_cli.engine.segment`) calls the same kernels
without returning to Python, so each rule exists once.

Layouts (float64 vectors, owned by the protocol objects, written in place):

* ``TF`` (:data:`TF_SIZE`): the push profile's start ``t0`` (``inf``: not started, the stand's
  share of the body weight only), duration, peak (plus the weight term), the body-weight
  feed-forward, the profile (1: rect, 0: half sine), the four legs' shares and the last force;
* ``H`` (:data:`H_SIZE`): the impact protocol's state (push start, the two logged push
  events, flight, impact seen, first touch, done) and its times.
"""
from __future__ import annotations

import math

from ..model.kernel_cache import njit

__all__ = ["TF_T0", "TF_T", "TF_PEAK", "TF_WBODY", "TF_RECT", "TF_SHARE", "TF_FNOW", "TF_SIZE", "push_force",
           "H_TPUSH0", "H_LOG_START", "H_LOG_END", "H_IMPACT", "H_AIR", "H_TTOUCH", "H_DONE", "H_T", "H_AFTER_PUSH",
           "H_AFTER_TOUCH", "H_DT", "H_TIMEOUT", "H_SIZE", "E_PUSH_START", "E_PUSH_END", "E_FLIGHT", "E_IMPACT",
           "impact_before_events", "impact_after"]

TF_T0, TF_T, TF_PEAK, TF_WBODY, TF_RECT = range(5)
TF_SHARE = 5           # (4,)
TF_FNOW = 9
TF_SIZE = 10

H_TPUSH0, H_LOG_START, H_LOG_END, H_IMPACT, H_AIR, H_TTOUCH, H_DONE = range(7)
H_T, H_AFTER_PUSH, H_AFTER_TOUCH, H_DT, H_TIMEOUT = range(7, 12)
H_SIZE = 12

#: event bits of :func:`impact_before_events` and :func:`impact_after`
E_PUSH_START, E_PUSH_END, E_FLIGHT, E_IMPACT = 1, 2, 4, 8


@njit
def push_force(TF, t_s, contact, R, f):
    """The task force of tick ``t_s`` into ``f`` (4, 3), body frame: zero for every leg, then
    for each leg in ``contact`` the world-vertical push ``-s_i (F(t) + W_ff)`` once the profile
    has started (``F = shape(t) (peak + weight term)``, the half sine or rect of duration
    ``T`` from ``t0``), ``-W_ff / 4`` before, turned into the body frame by the IMU attitude
    ``R`` (row ``w_i R``: the world force's components along the body axes). Nothing when no
    foot is down. ``TF[TF_FNOW]``: the profile's force ``F`` now."""
    for l in range(4):
        for i in range(3):
            f[l, i] = 0.0
    F = 0.0
    t0 = TF[TF_T0]
    started = math.isfinite(t0)
    if started:
        T = TF[TF_T]
        shape = 0.0
        if not (t_s < t0 or t_s >= t0 + T):
            shape = 1.0 if TF[TF_RECT] != 0.0 else 1.0 * math.sin(math.pi * (t_s - t0) / T)
        F = shape * TF[TF_PEAK]
    TF[TF_FNOW] = F
    anyc = False
    for l in range(4):
        anyc = anyc or contact[l]
    if not anyc:
        return
    for l in range(4):
        if not contact[l]:
            continue
        wz = TF[TF_SHARE + l] * -(F + TF[TF_WBODY]) if started else -TF[TF_WBODY] / 4.0
        for j in range(3):
            f[l, j] = 0.0 * R[0, j] + 0.0 * R[1, j] + wz * R[2, j]


@njit
def impact_before_events(H, t_s):
    """The impact protocol's events due before the controller's step at ``t_s`` (pure): the
    push start (at the settle instant) and the push end, as bits :data:`E_PUSH_START`,
    :data:`E_PUSH_END`, each once (``H[H_LOG_*]``)."""
    m = 0
    if H[H_LOG_START] == 0.0 and t_s >= H[H_TPUSH0] - 1e-9:
        m |= E_PUSH_START
    if H[H_LOG_END] == 0.0 and t_s >= H[H_TPUSH0] + H[H_T] - 1e-9:
        m |= E_PUSH_END
    return m


@njit
def impact_after(H, t_s, contact):
    """The impact protocol after the step of ``t_s`` (the new observation's ``contact``), in
    place in ``H``: done ``after_push_s`` after the push start or the landing window after the
    first touch after a flight; the first touch; the flight (all feet off after the push
    start) and the impact (all four down again after the push). Returns the events to report
    (:data:`E_FLIGHT`, :data:`E_IMPACT`). Nothing before the push has started."""
    t0 = H[H_TPUSH0]
    if not math.isfinite(t0):
        return 0
    dt = H[H_DT]
    if t_s + dt >= t0 + H[H_AFTER_PUSH] - 1e-9 or t_s + dt >= H[H_TTOUCH] + H[H_AFTER_TOUCH] - 1e-9:
        H[H_DONE] = 1.0
    anyc = False
    allc = True
    for l in range(contact.shape[0]):
        anyc = anyc or contact[l]
        allc = allc and contact[l]
    if H[H_AIR] != 0.0 and not math.isfinite(H[H_TTOUCH]) and anyc:
        H[H_TTOUCH] = t_s
    m = 0
    if H[H_IMPACT] == 0.0:
        if t_s > t0 and not anyc:
            if H[H_AIR] == 0.0:
                m |= E_FLIGHT
            H[H_AIR] = 1.0
        if H[H_AIR] != 0.0 and allc and t_s >= t0 + H[H_T]:
            H[H_IMPACT] = 1.0
            m |= E_IMPACT
    return m
