"""Compiled run segments: many 1 kHz ticks of one run in one compiled call (issue 25).

A tick of a simulated run (:func:`scitdog_cli.engine.run.engine_tick`) is ``hooks.before ->
controller.step -> backend.apply_action -> hooks.after -> recorder``. Its arithmetic is already
compiled (the outer tick, :mod:`scitdog_cli.control.outer_tick`; the period of firmware and
physics, :func:`scitdog_cli.backends.sim.tick.period`); what stayed in Python was the glue
between them, ~45-70 us per tick, more than a third of a tick and all of it under the GIL.
:func:`segment` runs that glue too, for as many ticks as nothing needs Python:

* the trajectory (a hold: the feet at their nominal points), the outer tick with its task force
  (:func:`scitdog_cli.experiments.protocol.push_force`: the impact push, the stance weight
  support), the truth, the period (MuJoCo stepped through its C API), the applied torques, the
  rows of :class:`~scitdog_cli.engine.recorder.MemoryRecorder`;
* the hooks' per-tick rules (:class:`~scitdog_cli.experiments.base.CompiledHooks`): none, or
  the impact protocol's settle test (:func:`scitdog_cli.analysis.settle.settle_update`), push
  events and landing (:mod:`scitdog_cli.experiments.protocol`), the same kernels the Python
  hooks call;
* the sensor noise: each generator's normal draws of the whole segment are drawn before the call
  (a generator's stream does not depend on how its draws are split into calls) and, when the
  segment stops early, the generator is set back and advanced by what was used.

It returns to Python (:class:`Segment`) when Python has work: an event to report, the settle
instant (push shares, messages), a push event, a failure (a controller error, a diverged
state: the owners raise their errors), the end of the run or of the segment (``max_ticks``:
signals, the run guard and progress are served between segments). Every tick computes the
same operations in the same order as :func:`~scitdog_cli.engine.run.engine_tick`, so a run is
bit-identical with and without segments (tests/engine/test_segment.py).

A run takes segments when every part has a compiled form (:meth:`Segment.build`: the fused
controller with a hold trajectory, the sim backend's compiled period, hooks with
``compiled()``, an in-memory or no recorder); otherwise its ticks run in Python as before.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..analysis.settle import settle_update
from ..backends.sim.tick import B_T_BASE, period, truth
from ..control.outer_tick import O_XDES, OK, outer_post, outer_pre
from ..experiments.base import HOOKS_IMPACT
from ..experiments.protocol import H_DONE, H_TIMEOUT, H_TPUSH0, impact_after, impact_before_events, push_force
from ..model.kernel_cache import AVAILABLE, njit
from ..model.kinematics import radial_r

__all__ = ["AVAILABLE", "segment", "Segment", "compiled_run", "END", "LIMIT", "BEFORE", "SETTLE", "EVENTS", "CTRL_ERROR",
           "DIVERGED", "I_K", "I_CODE", "I_STEPS", "I_RING_W", "I_USED_I", "I_USED_S", "I_ARG", "I_TRUTH",
           "I_SIZE"]

#: what :func:`segment` stopped for (``I[I_CODE]``)
END, LIMIT, BEFORE, SETTLE, EVENTS, CTRL_ERROR, DIVERGED = range(7)
#: the int64 state vector I: next tick, stop code, physics steps, ring slot, draws used (current,
#: sensors), the stop's argument (settle result, events, error code), steps at which the truth was computed
I_K, I_CODE, I_STEPS, I_RING_W, I_USED_I, I_USED_S, I_ARG, I_TRUTH = range(8)
I_SIZE = 8
#: the float state vector X: the next IMU sample time
X_IMU_NEXT = 0


@njit
def _truth_now(I, tv, toff, last_load, sdata, s_com, xpos, xquat, body, site_xpos, foot_site, grf, contact_N,
               truth_contact):
    """SimBackend.truth at the current state (once per state: ``I[I_TRUTH]``)."""
    if I[I_TRUTH] != I[I_STEPS]:
        truth(tv, toff, last_load, sdata, s_com, xpos, xquat, body, site_xpos, foot_site, grf, contact_N,
              truth_contact)
        I[I_TRUTH] = I[I_STEPS]


@njit
def segment(k0, k1, n_ticks, dt_s, I, X,
            # controller
            sv, off, P, W, coef, state, prev, start, xdd, R, out, x_nominal, o_applied, tf_on, TF, f,
            # the observation (views of obs_flat) and the hooks
            q_m, dq_m, tau_meas, quat, gyro, hooks_kind, H, S, com_ring, wmax_ring,
            # backend: the period
            C, dflags, dsbl, n_phys, merged, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, applied, sdata, imu,
            meas, grf, ring, obs_flat, foot, est_contact, est_fn, cw, warn, warn_count,
            # backend: noise pools and timing
            pool_i, pool_s, n_cur, cur_size, n_enc, n_dq, n_imu, ts, imu_period, latency, B_T_BASE,
            # truth
            tv, toff, last_load, s_com, xpos, xquat, body, site_xpos, foot_site, contact_N, truth_contact,
            o_dql, o_qload,
            # recorder (row of tick k: k - row0)
            record, row0, orows, trows, irows, has_inner, nt, c_r2, c_r0):
    """Ticks ``k0`` .. ``k1 - 1`` of a run of ``n_ticks`` (tick k at ``t = k dt_s``) as
    :func:`~scitdog_cli.engine.run.engine_tick` runs them, until one needs Python (module
    docstring). ``I``/``X``: the scalar state in and out; ``I[I_K]`` the tick to continue
    with, ``I[I_CODE]`` why it stopped (:data:`END` .. :data:`DIVERGED`). The other arguments
    are the owners' arrays (:meth:`Segment.build`)."""
    n_sub = ibuf.shape[0]
    ns = n_sub * n_phys
    ci = I[I_USED_I]
    cs = I[I_USED_S]
    k = k0
    while k < k1:
        t = k * dt_s
        # --- hooks.before
        if hooks_kind == HOOKS_IMPACT:
            if not math.isfinite(H[H_TPUSH0]):
                _truth_now(I, tv, toff, last_load, sdata, s_com, xpos, xquat, body, site_xpos, foot_site, grf,
                           contact_N, truth_contact)
                ok = settle_update(S, com_ring, wmax_ring, t, tv[toff[1]:toff[1] + 3], tv[o_dql:o_dql + 12])
                if ok or t >= H[H_TIMEOUT] - 1e-9:
                    I[I_K], I[I_CODE], I[I_ARG] = k, SETTLE, 1 if ok else 0
                    I[I_USED_I], I[I_USED_S] = ci, cs
                    return
            elif impact_before_events(H, t) != 0:
                I[I_K], I[I_CODE] = k, BEFORE
                I[I_USED_I], I[I_USED_S] = ci, cs
                return
        # --- controller.step: the hold trajectory, the outer tick with its task force
        for i in range(sv.shape[0]):
            sv[i] = 0.0
        ox = off[O_XDES]
        for l in range(4):
            for j in range(3):
                sv[ox + 3 * l + j] = x_nominal[l, j]
                xdd[l, j] = 0.0
        rc = outer_pre(sv, off, P, W, coef, state, q_m, dq_m, tau_meas, quat, gyro, foot, prev, start, xdd, R, t)
        if rc != OK:
            I[I_K], I[I_CODE], I[I_ARG] = k, CTRL_ERROR, rc
            I[I_USED_I], I[I_USED_S] = ci, cs
            return
        if tf_on:
            push_force(TF, t, foot, R, f)
            outer_post(sv, off, P, W, f, True, q_m, dq_m, foot, start, quat, gyro, out)
        else:
            outer_post(sv, off, P, W, xdd, False, q_m, dq_m, foot, start, quat, gyro, out)
        # --- the truth at t_k (what /truth row k holds)
        if record:
            _truth_now(I, tv, toff, last_load, sdata, s_com, xpos, xquat, body, site_xpos, foot_site, grf,
                       contact_N, truth_contact)
        # --- backend.apply_action: the period's draws, the IMU's and the ring's bookkeeping, the period
        steps = I[I_STEPS]
        if n_cur:
            for i in range(n_cur):
                NZ[i] = pool_i[ci + i]
            ci += n_cur
        t_end = (steps + ns) * ts
        imu_sample = t_end + 1e-12 >= X[X_IMU_NEXT]
        nd = n_enc + n_dq + (n_imu if imu_sample else 0)
        if nd:
            o = cur_size if n_enc else 2 * cur_size
            for i in range(nd):
                NZ[o + i] = pool_s[cs + i]
            cs += nd
        B[B_T_BASE] = steps * ts
        if imu_sample:
            nxt = X[X_IMU_NEXT] + imu_period
            if nxt <= t_end:
                nxt = t_end + imu_period
            X[X_IMU_NEXT] = nxt
        w = 0
        r = 0
        if latency:
            w = (I[I_RING_W] + 1) % (latency + 1)
            I[I_RING_W] = w
            r = (w - latency) % (latency + 1)
        nwarn = period(C, dflags, dsbl, n_phys, merged, B, FW, EN, sat, qpos, qvel, ctrl, NZ, ibuf, IX, out,
                       applied, sdata, imu, imu_sample, meas, grf, ring, w, r, obs_flat, foot, est_contact, est_fn,
                       cw, warn)
        I[I_STEPS] = steps + ns
        if nwarn != warn_count:
            I[I_K], I[I_CODE] = k, DIVERGED
            I[I_USED_I], I[I_USED_S] = ci, cs
            return
        # --- controller.record_applied
        for i in range(12):
            sv[o_applied + i] = applied[i]
        # --- recorder.tick (before hooks.after: neither reads what the other writes)
        if record:
            row = k - row0
            for i in range(sv.shape[0]):
                orows[row, i] = sv[i]
            trows[row, 0] = t
            for i in range(nt):
                trows[row, 1 + i] = tv[i]
            for l in range(4):
                trows[row, 1 + nt + l] = radial_r(math.cos(tv[o_qload + 3 * l + 2]), c_r2, c_r0)
            if has_inner:
                for s in range(n_sub):
                    for i in range(ibuf.shape[1]):
                        irows[row * n_sub + s, i] = ibuf[s, i]
        # --- hooks.after
        ev = 0
        done = False
        if hooks_kind == HOOKS_IMPACT:
            ev = impact_after(H, t, foot)
            done = H[H_DONE] != 0.0
        k += 1
        if ev != 0:
            I[I_K], I[I_CODE], I[I_ARG] = k, EVENTS, ev
            I[I_USED_I], I[I_USED_S] = ci, cs
            return
        if done or k >= n_ticks:
            I[I_K], I[I_CODE] = k, END
            I[I_USED_I], I[I_USED_S] = ci, cs
            return
    I[I_K], I[I_CODE] = k, LIMIT
    I[I_USED_I], I[I_USED_S] = ci, cs


def compiled_run(run) -> bool:
    """Whether the resolved run (:class:`~scitdog_cli.engine.resolve.ResolvedRun`) will tick in
    compiled segments, known before it is built: numba, the simulated backend, a leg
    controller, and an experiment type that says its ticks compile
    (:meth:`~scitdog_cli.experiments.base.ExperimentType.compiled_ticks`). The executor lays
    its processes and threads out by it."""
    return bool(AVAILABLE and getattr(run.exp, "backend", "sim") == "sim" and not run.backend_opts
                and run.spec is not None and run.etype.compiled_ticks(run.exp))


class Segment:
    """A run's compiled segments: the owners' arrays gathered once (:meth:`build`), then
    :meth:`run` per segment. Only :mod:`scitdog_cli.engine.run` drives it."""

    #: ticks per segment at most (the run guard, signals and progress are served between them)
    max_ticks = 250

    def __init__(self, backend, world, obs, rec, ctrl_a: dict, back_a: dict, rec_a: dict | None, hooks,
                 n_ticks: int):
        self.backend, self.world, self.obs, self.rec = backend, world, obs, rec
        self.c, self.b, self.r, self.hooks_obj, self.n_ticks = ctrl_a, back_a, rec_a, hooks, n_ticks
        self.tf_on = ctrl_a["TF"] is not None
        self.I = np.zeros(I_SIZE, dtype=np.int64)
        self.X = np.zeros(1)
        self.f = np.zeros((4, 3))
        self.TF = ctrl_a["TF"] if ctrl_a["TF"] is not None else np.zeros(1)
        e = np.zeros((1, 1))
        r = rec_a
        #: the recorder's arguments of :func:`segment` (record, rows of /outer, /truth, /inner, ...)
        self.staged = bool(r is not None and r["staged"])       # rows from 0 per segment (a log's staging)
        self.rec_args = ((e, e, e, False, 0, 0.0, 0.0) if r is None else
                         (r["outer"], r["truth"], e if r["inner"] is None else r["inner"], r["inner"] is not None,
                          int(r["nt"]), float(r["c_r2"]), float(r["c_r0"])))

    @classmethod
    def build(cls, backend, world, ctrl, hooks, rec, obs, n_ticks: int) -> Segment | None:
        """The segments of this run, or None when a part has no compiled form (module docstring)."""
        if not AVAILABLE:
            return None
        seg_b = getattr(backend, "segment_arrays", None)
        seg_c = getattr(ctrl, "segment_arrays", None)
        if seg_b is None or seg_c is None or getattr(hooks, "compiled", None) is None:
            return None
        ca = seg_c(obs)
        if ca is None:
            return None
        ba = seg_b()
        if ba is None:
            return None
        ra = None
        if rec.ch is not None:
            get = getattr(rec, "segment_arrays", None)
            ra = get(cls.max_ticks) if get is not None else None
            if ra is None:
                return None
        return cls(backend, world, obs, rec, ca, ba, ra, hooks, int(n_ticks))

    def run(self, k0: int, dt_s: float) -> int:
        """Run from tick ``k0`` until something needs Python: the hooks' current compiled form
        decides (None: nothing runs, the code :data:`BEFORE`). Returns the stop code; the next
        tick is ``self.I[I_K]``; the backend's state is synced back."""
        hk = self.hooks_obj.compiled()
        I = self.I
        if hk is None:
            I[I_K], I[I_CODE] = k0, BEFORE
            return BEFORE
        c, b = self.c, self.b
        k1 = min(self.n_ticks, k0 + self.max_ticks)
        rec = self.r is not None
        if rec:
            k1 = self.rec.segment_begin(k0, k1, self.world)
        backend_steps, ring_w, imu_next, warn_count, truth_now = self.backend.segment_state()
        m = k1 - k0
        ri, rs = b["rng_current"], b["rng_sensors"]
        need_i = m * b["n_cur"]
        need_s = m * (b["n_enc"] + b["n_dq"] + b["n_imu"])
        st_i = ri.bit_generator.state if need_i else None
        st_s = rs.bit_generator.state if need_s else None
        pool_i = ri.standard_normal(need_i) if need_i else np.zeros(1)
        pool_s = rs.standard_normal(need_s) if need_s else np.zeros(1)
        I[:] = 0
        I[I_STEPS], I[I_RING_W] = backend_steps, ring_w
        I[I_TRUTH] = backend_steps if truth_now else -1
        self.X[X_IMU_NEXT] = imu_next
        obs = self.obs
        w0 = time.perf_counter_ns()
        segment(k0, k1, self.n_ticks, float(dt_s), I, self.X,
                c["sv"], c["off"], c["P"], c["W"], c["coef"], c["state"], c["prev"], c["start"], c["xdd"], c["R"],
                c["out"], c["x_nominal"], c["o_applied"], self.tf_on, self.TF, self.f,
                obs.q_motor, obs.dq_motor, obs.tau_measured_Nm, obs.imu_quat, obs.imu_gyro,
                hk.kind, hk.H, hk.settle_state, hk.com_ring, hk.wmax_ring,
                b["C"], b["dflags"], b["dsbl"], b["n_phys"], b["merged"], b["B"], b["FW"], b["EN"], b["sat"],
                b["qpos"], b["qvel"], b["ctrl"], b["NZ"], b["ibuf"], b["IX"], b["applied"], b["sdata"], b["imu"],
                b["meas"], b["grf"], b["ring"], b["obs_flat"], b["foot"], b["est_contact"], b["est_fn"], b["cw"],
                b["warn"], warn_count, pool_i, pool_s, b["n_cur"], b["cur_size"], b["n_enc"], b["n_dq"],
                b["n_imu"], b["timestep_s"], b["imu_period_s"], b["latency"], B_T_BASE,
                b["tv"], b["toff"], b["last_load"], b["s_com"], b["xpos"], b["xquat"], b["body"], b["site_xpos"],
                b["foot_site"], b["contact_N"], b["truth_contact"], b["dq_load_at"], b["q_load_at"],
                rec, k0 if self.staged else 0, *self.rec_args)
        wall = time.perf_counter_ns() - w0
        used_i, used_s = int(I[I_USED_I]), int(I[I_USED_S])
        if st_i is not None and used_i != need_i:      # stopped early: the generator as if drawn per period
            ri.bit_generator.state = st_i
            if used_i:
                ri.standard_normal(out=pool_i[:used_i])
        if st_s is not None and used_s != need_s:
            rs.bit_generator.state = st_s
            if used_s:
                rs.standard_normal(out=pool_s[:used_s])
        self.backend.set_segment_state(int(I[I_STEPS]), int(I[I_RING_W]), float(self.X[X_IMU_NEXT]),
                                       int(I[I_TRUTH]) == int(I[I_STEPS]))
        if rec:
            self.rec.segment_rows(k0, int(I[I_K]), wall, self.world)
        return int(I[I_CODE])
