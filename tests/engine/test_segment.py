"""Compiled run segments (engine/segment.py): many ticks in one call, bit-identical to ticking.

The reference is the same run ticked in Python one tick at a time (``Ticker.segments =
False``: :func:`engine_tick` per tick, the path every run took before). Every recorded row
(/outer, /truth, /inner), every event, the protocol numbers, the final state of the physics and
of both noise generators must be equal bit for bit, for the impact protocol (settle test, push
events, flight and landing in the kernel), the drop, short segments (every stop and restart,
the noise pools set back), a diverging run (the same error), and a run whose trajectory has no
compiled form (a gait: it must fall back, not run wrong).
"""
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import QUICK_IMPACT

from scitdog_cli.config import Project
from scitdog_cli.engine import run as engine_run
from scitdog_cli.engine import segment as seg_mod
from scitdog_cli.engine.batch import RobotRun, _Robot
from scitdog_cli.engine.run import Ticker, build_run, close_run, start_run, tick_loop
from scitdog_cli.model.kernel_cache import available
from scitdog_cli.studies.plan import make_request

_TICK = Ticker.tick            # the Python tick, counted below

pytestmark = pytest.mark.skipif(not available(), reason="compiled segments need numba")


def _run(project, exp, controller, overrides, segments: bool, monkeypatch, max_ticks: int | None = None):
    """One robot of a batch ticked to its end; its recorder, backend, run state and Python ticks."""
    monkeypatch.setattr(Ticker, "segments", segments)
    if max_ticks is not None:
        monkeypatch.setattr(seg_mod.Segment, "max_ticks", max_ticks)
    calls = []

    def counted(self, k):
        calls.append(k)
        return _TICK(self, k)

    monkeypatch.setattr(Ticker, "tick", counted)
    req = make_request(project, exp, controller, list(overrides))
    r = _Robot(RobotRun(req.run))
    assert r.build()
    err = None
    try:
        while not r.step():
            pass
    except Exception as e:            # a failing run: its error is the result
        err = f"{type(e).__name__}: {e}"
    s = r.s
    out = SimpleNamespace(rec=s.rec, backend=s.backend, hooks=s.hooks, k=r.k, err=err, python_ticks=calls,
                          has_segment=r.ticker.seg is not None)
    return out


def _same_run(a, b):
    assert a.err == b.err
    assert a.rec.n_rows == b.rec.n_rows
    assert a.err is not None or a.k == b.k
    for topic, arr in a.rec._arr.items():
        per = a.rec.ch[topic][1]
        x, y = arr[:a.rec.n_rows * per], b.rec._arr[topic][:b.rec.n_rows * per]
        assert np.array_equal(x, y, equal_nan=True), f"{topic} differs"
    assert a.rec.events == b.rec.events
    assert a.hooks.protocol == b.hooks.protocol
    ba, bb = a.backend, b.backend
    for name in ("qpos", "qvel", "qacc_warmstart", "ctrl"):
        assert np.array_equal(getattr(ba.data, name), getattr(bb.data, name)), name
    assert ba._steps == bb._steps
    if a.err is None:       # a failed period raises before the observation's time moves on
        assert ba.get_latest_observation().t_s == bb.get_latest_observation().t_s
    for g in ("_rng", "_rng_il"):      # the noise streams left where ticking leaves them
        assert getattr(ba, g).bit_generator.state == getattr(bb, g).bit_generator.state, g


@pytest.fixture(scope="module")
def project():
    return Project.load()


def test_impact_in_segments_is_bit_identical(project, monkeypatch):
    """The impact protocol: the settle test, the push's start and end, the flight, the landing
    and the early end run in the kernel; Python runs only the ticks that report."""
    ov = [*QUICK_IMPACT, ("inputs.peak_N", 800.0)]
    ref = _run(project, "impact", "nonlinear", ov, False, monkeypatch)
    got = _run(project, "impact", "nonlinear", ov, True, monkeypatch)
    assert got.has_segment
    _same_run(ref, got)
    msgs = [m for _, _, m, _ in got.rec.events]
    assert any(m.startswith("flight") for m in msgs) and any(m.startswith("impact detected") for m in msgs)
    assert got.hooks.done and got.k < ref.rec._n          # ended by the protocol, not the duration
    # Python ran the push's two events' ticks (the settle instant resumes the tick, it is not a tick call)
    assert len(got.python_ticks) <= 3, got.python_ticks
    assert len(ref.python_ticks) == ref.k


def test_drop_in_short_segments_is_bit_identical(project, monkeypatch):
    """7-tick segments: every stop and restart, the noise drawn per segment in one block."""
    ref = _run(project, "drop", "linear-hs-ld", [("duration_s", 0.6)], False, monkeypatch)
    got = _run(project, "drop", "linear-hs-ld", [("duration_s", 0.6)], True, monkeypatch, max_ticks=7)
    assert got.has_segment
    _same_run(ref, got)
    assert got.python_ticks == [0]          # the drop's event at the first tick


def test_stance_support_and_no_noise_are_bit_identical(project, monkeypatch):
    """The drop with the stance weight support (a task force) and ideal sensors (no draws)."""
    ov = [("duration_s", 0.5), ("inputs.body_weight_ff", 1.0), ("robot.sensors.mode", "ideal"), ("robot.sensors.contact", "ideal")]
    ref = _run(project, "drop", "nonlinear", ov, False, monkeypatch)
    got = _run(project, "drop", "nonlinear", ov, True, monkeypatch, max_ticks=40)
    assert got.has_segment
    _same_run(ref, got)


def test_divergence_in_a_segment_raises_the_same_error(project, monkeypatch):
    """A state the period's test rejects: the backend's own diagnosis, at the same tick."""
    ov = [("duration_s", 0.5), ("robot.sim.divergence_limit", 0.5)]
    ref = _run(project, "drop", "linear-hs-ld", ov, False, monkeypatch)
    got = _run(project, "drop", "linear-hs-ld", ov, True, monkeypatch)
    assert ref.err is not None and "diverged" in ref.err
    _same_run(ref, got)


def test_a_gait_falls_back_to_ticking(project, monkeypatch):
    """A CPG trajectory has no compiled form: the run ticks in Python, as before."""
    got = _run(project, "trot", "nonlinear", [("duration_s", 0.3)], True, monkeypatch)
    assert not got.has_segment
    assert len(got.python_ticks) == got.k


def test_a_single_run_without_a_log_takes_segments(project, monkeypatch):
    """``tick_loop`` (``scitdog run`` without a log, the bench's no-logging run) ticks in segments."""
    monkeypatch.setattr(Ticker, "segments", True)
    calls = []
    real = engine_run.engine_tick
    monkeypatch.setattr(engine_run, "engine_tick", lambda *a, **k: (calls.append(a[0]), real(*a, **k))[1])
    req = make_request(project, "drop", "linear-hs-ld", [("duration_s", 0.4)])
    s = build_run(req.run, log_enabled=False, progress=False)
    start_run(s)
    shown = []
    n = tick_loop(s.backend, s.world, s.ctrl, s.hooks, s.rec, s.obs, s.n_ticks, SimpleNamespace(update=shown.append))
    close_run(s)
    assert n == s.n_ticks == 400
    assert calls == [0]
    assert shown[0] == 0 and shown == sorted(shown) and shown[-1] >= 300


def _messages(path):
    """Every message of an MCAP log by topic: (log time, bytes), in log-time order."""
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as fh:
        for _, ch, m in make_reader(fh).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((m.log_time, m.data))
    return out


def test_a_logged_run_in_segments_writes_the_same_log(project, monkeypatch, tmp_path):
    """``scitdog run`` with its log: every message of /outer, /truth, /inner, /tf, /scene and
    /events is the same, byte for byte at the same log time (the log's clock fixed for both);
    /timing has a row per tick either way (a segment's ticks carry its mean wall time)."""
    import scitdog_cli.logs.writer as lw

    class _Clock:
        def __getattr__(self, name):
            return getattr(__import__("time"), name)

        def time_ns(self):
            return 1_700_000_000_000_000_000

    monkeypatch.setattr(lw, "time", _Clock())
    req = make_request(project, "impact", "nonlinear", [*QUICK_IMPACT, ("inputs.peak_N", 800.0)])
    logs = {}
    for segs in (False, True):
        monkeypatch.setattr(Ticker, "segments", segs)
        res = engine_run.run_resolved(req.run, out_path=tmp_path / f"{segs}.mcap", progress=False)
        logs[segs] = (res, _messages(tmp_path / f"{segs}.mcap"))
    (ra, a), (rb, b) = logs[False], logs[True]
    assert ra.metrics == rb.metrics or all(
        ra.metrics[k] == rb.metrics[k] or (ra.metrics[k] != ra.metrics[k] and rb.metrics[k] != rb.metrics[k])
        for k in ra.metrics)
    assert sorted(a) == sorted(b)
    for topic in a:
        if topic == "/timing":
            assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]]
            continue
        assert len(a[topic]) == len(b[topic]), topic
        assert a[topic] == b[topic], topic
    assert len(a["/tf"]) > 10 and len(a["/inner"]) == 5 * len(a["/outer"])


def test_compiled_run_says_which_runs_take_segments(project):
    """The executor's layout reads :func:`compiled_run` before anything is built: for the first
    controller of every experiment file it must say what building the run finds."""
    from scitdog_cli.engine.segment import compiled_run
    from scitdog_cli.studies.executor import LocalExecutor

    seen = {}
    for name in sorted(project.experiment_files()):
        exp, _ = project.experiment(name)
        if exp.backend != "sim":
            continue
        ctrl = (exp.controllers or [None])[0]
        req = make_request(project, name, ctrl, [("duration_s", 0.01)])
        s = build_run(req.run, log_enabled=False, progress=False)
        start_run(s)
        try:
            tk = Ticker(s.backend, s.world, s.ctrl, s.hooks, s.rec, s.obs, s.n_ticks)
            tk.tick(0)              # the drop's hooks compile from its second tick (the first logs the drop)
            built = tk.seg is not None and s.hooks.compiled() is not None
        finally:
            close_run(s)
        assert compiled_run(req.run) == built, name
        seen[name] = built
        tasks = [(0, {"run": req.run}), (1, {"run": req.run})]
        jobs, threads, _ = LocalExecutor(2, 8, None).layout(tasks)
        assert (jobs, threads) == ((1, 2) if built else (2, 1)), name
        assert LocalExecutor(2, 8, 3).layout(tasks)[:2] == (2, 3)
    assert seen["impact"] and seen["drop"] and not seen["trot"]
