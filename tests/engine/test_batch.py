"""The batched engine (engine/batch.py): many robots per process, same results as single runs.

Every robot of a batch is the same set of objects as its single run, so its metrics must be
those of ``scitdog run`` (computed from the finished MCAP) to 1e-9 relative, over a mixed
batch on two threads: two experiment types, two controllers, two push peaks, two seeds. The
in-memory signals must be the very arrays the log holds; a diverging robot must fail alone;
logs written by a batch must be reused by config hash like any other.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import QUICK_IMPACT, ROOT, same_metrics

from scitdog_cli.config import Project
from scitdog_cli.engine.batch import RobotRun, run_batch
from scitdog_cli.engine.recorder import MemoryRecorder
from scitdog_cli.engine.resolve import resolve
from scitdog_cli.engine.run import build_run, close_run, log_view, run_experiment, start_run, tick_loop
from scitdog_cli.studies.executor import batches, execute, run_batch_tasks, task_for
from scitdog_cli.studies.plan import make_request

SHORT_DROP = (("duration_s", 0.5),)
SHORT_TROT = (("duration_s", 0.4),)


def _close(a: dict, b: dict, rel: float = 1e-9) -> list[str]:
    """Keys whose values differ by more than ``rel`` relative (NaN equals NaN, None is NaN)."""
    assert a.keys() == b.keys()
    bad = []
    for k in a:
        x, y = (math.nan if a[k] is None else a[k]), (math.nan if b[k] is None else b[k])
        if math.isnan(x) and math.isnan(y):
            continue
        if not abs(x - y) <= rel * max(abs(x), abs(y), 1e-300):
            bad.append(k)
    return bad


@pytest.fixture(scope="module")
def project():
    return Project.load(ROOT)


def test_mixed_batch_equals_single_runs(project, tmp_path):
    impact = [("nonlinear", 500.0, 1), ("linear-hs-ld", 800.0, 2), ("linear-hs-ld", 500.0, 1),
              ("nonlinear", 800.0, 2)]
    robots = [RobotRun(resolve(project, "impact", c, tuple(QUICK_IMPACT + [("inputs.peak_N", pk)]), seed=sd))
              for c, pk, sd in impact]
    robots += [RobotRun(resolve(project, "drop", "nonlinear", SHORT_DROP, seed=3)),
               RobotRun(resolve(project, "trot", "nonlinear", SHORT_TROT, seed=4))]
    out, stats = run_batch(robots, threads=2)
    assert stats["robots"] == 6 and stats["threads"] == 2 and stats["failed"] == 0, [o.error for o in out]
    early = 0
    for r, o in zip(robots, out):
        single = run_experiment(project, r.run.experiment, r.run.controller, overrides=list(r.run.overrides), seed=r.run.seed,
                                out_dir=tmp_path, progress=False)
        assert o.result.config_hash == single.config_hash
        assert o.result.duration_s == single.duration_s        # the protocol ended both at the same tick
        early += o.result.duration_s < 1.6 - 1e-9 and r.run.experiment == "impact"
        assert len(single.metrics) > (20 if r.run.experiment != "trot" else 4)
        assert _close(o.result.metrics, single.metrics) == [], (r.run.experiment, r.run.controller)
        assert same_metrics(o.result.metrics, single.metrics)   # in fact bit-identical
        assert {k: c["pass"] for k, c in o.result.criteria.items()} == \
            {k: c["pass"] for k, c in single.criteria.items()}
    assert early == 4          # every impact run was ended by its hooks before duration_s
    # physics steps: the runs' simulated time over the 0.2 ms step
    assert stats["physics_steps"] == sum(round(o.result.duration_s / 2e-4) for o in out)


def test_memory_signals_are_the_logged_arrays(project, tmp_path):
    ov = list(QUICK_IMPACT) + [("duration_s", 0.35)]
    s = build_run(resolve(project, "impact", "nonlinear", ov, seed=5), out_dir=tmp_path, recorder=MemoryRecorder)
    start_run(s)
    n = tick_loop(s.backend, s.world, s.ctrl, s.hooks, s.rec, s.obs, s.n_ticks, SimpleNamespace(update=lambda k: None))
    s.rec.finish(n, s.n_ticks)
    close_run(s)
    mem = s.rec.view()
    from scitdog_cli.logs.reader import read_run

    single = run_experiment(project, "impact", "nonlinear", overrides=ov, seed=5, out_dir=tmp_path, progress=False)
    logged = log_view(read_run(single.log))
    assert n == 350 and "/inner" in logged.channels
    assert set(mem.channels) == {"/outer", "/truth"}           # impact's metrics read no /inner
    _same_arrays(mem, logged)
    assert (mem.experiment, mem.controller, mem.robot, mem.protocol) == \
        (logged.experiment, logged.controller, logged.robot, logged.protocol)
    assert mem.protocol and mem.experiment["type"] == "impact"
    # a type whose metrics read the 5 kHz channel keeps it (no controller: the firmware alone)
    ov = [("duration_s", 0.3)]
    s = build_run(resolve(project, "pi_torque", None, ov), out_dir=tmp_path, recorder=MemoryRecorder)
    start_run(s)
    n = tick_loop(s.backend, s.world, s.ctrl, s.hooks, s.rec, s.obs, s.n_ticks, SimpleNamespace(update=lambda k: None))
    close_run(s)
    mem = s.rec.view()
    single = run_experiment(project, "pi_torque", None, overrides=ov, out_dir=tmp_path, progress=False)
    assert set(mem.channels) == {"/outer", "/truth", "/inner"}
    assert mem.channels["/inner"]["t_s"].shape == (5 * 300,)   # 5 firmware ticks per outer tick
    _same_arrays(mem, log_view(read_run(single.log)))


def _same_arrays(mem, logged):
    for topic, fields in mem.channels.items():
        lf = logged.channels[topic]
        assert list(fields) == list(lf), topic                  # the log's fields, in its order
        for name, a in fields.items():
            assert a.shape == lf[name].shape and a.dtype == lf[name].dtype, (topic, name)
            assert np.array_equal(a, lf[name], equal_nan=True), (topic, name)


def test_a_diverging_robot_fails_alone(project, tmp_path):
    good = make_request(project, "drop", "nonlinear", list(SHORT_DROP), seed=0)
    bad = make_request(project, "drop", "nonlinear", [*SHORT_DROP, ("robot.sim.divergence_limit", 1e-3)], seed=0)
    tasks = [(0, task_for(project, good, log=False)), (1, task_for(project, bad, log=False))]
    res, stats = run_batch_tasks(tasks, str(tmp_path), threads=1)
    res = dict(res)
    assert res[1]["ok"] is False and res[1]["error"].startswith("SimulationDiverged: simulation diverged at t = ")
    assert res[0]["ok"] and res[0]["log"] is None and not list(tmp_path.glob("*.mcap"))   # memory only
    single = run_experiment(project, "drop", "nonlinear", overrides=list(SHORT_DROP), seed=0, out_dir=tmp_path,
                            progress=False)
    assert _close(res[0]["metrics"], single.metrics) == []
    assert stats["failed"] == 1


def test_batches_are_balanced_and_cover_every_task():
    t = list(range(10))
    g = batches(t, 2, 32)
    assert g == [[0, 2, 4, 6, 8], [1, 3, 5, 7, 9]]        # one per worker, dealt round-robin
    g = batches(t, 2, 3)
    assert len(g) == 4 and sorted(x for b in g for x in b) == t and max(map(len, g)) == 3
    assert batches(t[:1], 4, 32) == [[0]] and batches([], 2, 8) == []


def test_batch_logs_are_reused_by_config_hash(project, tmp_path):
    reqs = [make_request(project, "drop", c, list(SHORT_DROP), seed=0) for c in ("nonlinear", "linear-hs-ld")]
    first = execute(project, reqs[:1], tmp_path, jobs=1, batch=8, progress=False)
    assert not first[0].reused and first[0].log.exists()
    both = execute(project, reqs, tmp_path, jobs=1, batch=8, progress=False)
    assert both[0].reused and both[0].log == first[0].log     # only the missing run was run
    assert not both[1].reused and both[1].log.exists()
    again = execute(project, reqs, tmp_path, jobs=1, batch=8, progress=False)
    assert all(o.reused for o in again)
    single = run_experiment(project, "drop", "linear-hs-ld", overrides=list(SHORT_DROP), seed=0,
                            out_dir=tmp_path / "single", progress=False)
    assert _close(both[1].metrics, single.metrics) == []


def test_bench_sweep_json(tmp_path):
    from scitdog_cli.cli import main

    r = CliRunner().invoke(main, ["--project", str(ROOT), "bench", "--sweep", "2", "--seconds", "0.2", "--repeat",
                                  "1", "--jobs", "1", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    s = out["sweep"]
    assert s["failed"] == 0 and s["points"] == 2 and s["robots_per_batch"] == [2]
    assert s["physics_steps"] == 2 * 1000                # 2 runs x 0.2 s / 0.2 ms
    # issue 25's targets and the ceiling beside the figures (one process: no two-core ceiling)
    assert out["target_sweep_vs_raw_core"] == 1.5 and out["target_per_cpu_s_vs_raw_core"] == 0.85
    assert out["per_cpu_s_vs_raw_core"] == s["per_cpu_s_vs_raw_core"] and out["ceiling_vs_raw_core"] is None
    assert out["sweep_vs_raw_core"] == pytest.approx(s["physics_steps_per_s"] / s["raw_mj_step_core_steps_per_s"],
                                                     rel=1e-3)
    # ticking alone: the batch's wall without its builds (one batch here), same steps
    assert s["ticking_s"] == pytest.approx(s["engine_wall_s"] - s["build_s"], abs=2e-3)
    assert s["ticking_vs_raw_core"] == pytest.approx(s["physics_steps"] / s["ticking_s"]
                                                     / s["raw_mj_step_core_steps_per_s"], rel=1e-2)  # ticking_s rounded to 1 ms
    assert s["ticking_s"] < s["wall_s"]             # the process start and the builds are outside it
    # two 0.2 s robots may fit in pages the first one already had: growth can be 0, never negative
    assert 0 <= s["memory"]["per_robot_MB"] < 100 and s["memory"]["batch_rss_peak_MB"][0] > 50
    assert s["rollout_physics_only"]["steps_per_s_5_per_call"] > 0


def test_bench_study_json():
    """`scitdog bench --study N`: N runs of studies/impact_unknowns.yaml's protocol (1.0 s drops
    from 0.15 m), the five controllers in turn, each run its own seed (6 runs: seeds 0 x 5 and
    1 for the first controller again), so none is reused; the rates are the runs over the wall
    and CPU seconds, the projection 2,000 runs at that rate."""
    from scitdog_cli.cli import main

    r = CliRunner().invoke(main, ["--project", str(ROOT), "bench", "--study", "6", "--jobs", "1", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)["study"]
    assert (s["runs"], s["distinct_config_hashes"], s["failed"], s["processes"]) == (6, 6, 0, 1)
    assert s["experiment"] == "drop" and s["controllers"] == ["nonlinear", "linear-hs-ld", "linear-hs-hd",
                                                              "linear-ls-ld", "linear-ls-hd"]
    assert s["sim_s"] == pytest.approx(6 * 1.0, abs=6e-3)          # six 1.0 s runs (to a tick each)
    assert s["runs_per_s"] == pytest.approx(6 / s["wall_s"], rel=2e-3)
    assert s["runs_per_cpu_s"] == pytest.approx(6 / s["cpu_s"], rel=2e-3)
    assert s["projected_min"] == pytest.approx(2000 / s["runs_per_s"] / 60, rel=2e-3)
    assert s["target_min"] == 15.0 and len(s["load_average"]) == 3


def _outer_rows(log) -> int:
    """Ticks of /outer already on disk in a log being written (salvaged: no footer yet)."""
    import warnings

    from scitdog_cli.logs.reader import read_run

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return len(read_run(log).channels["/outer"])
    except Exception:              # nothing complete written yet
        return 0


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGINT, 130, "SIGINT")])
def test_a_signal_finishes_every_log_of_a_batch(tmp_path, sig, code, word):
    """Ctrl-C or SIGTERM during a batched comparison: every robot's log is finished and says why."""
    env = dict(os.environ, SCITDOG_HOME=str(ROOT))
    # 120 s drops (no protocol end): ~20 s of wall time each even in compiled segments
    p = subprocess.Popen([sys.executable, "-m", "scitdog_cli", "compare", "nonlinear", "linear-hs-ld", "-e", "drop",
                          "--jobs", "1", "--no-progress", "--no-figures", "--out", str(tmp_path), "--set",
                          "duration_s=120", "--set", "inputs.compare_heights_m=[0.15]"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    # wait for a state, not for a time: both logs exist and the first has more than 100 ticks on
    # disk (read back as an unfinished file); the deadline only guards against a hang
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (len(list(tmp_path.glob("*.mcap"))) < 2
                                           or max(_outer_rows(f) for f in tmp_path.glob("*.mcap")) <= 100):
        time.sleep(0.1)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err
    logs = list(tmp_path.glob("*.mcap"))
    assert len(logs) == 2                               # one batch, two robots
    from scitdog_cli.logs.reader import read_run

    rows = []
    for log in logs:
        run = read_run(log, salvage=False)              # finished: indexed, no salvage needed
        assert any(word in e["message"] for e in run.events), [e["message"] for e in run.events]
        rows.append(len(run.channels["/outer"]))
    assert max(rows) > 100          # the first robot ran (the second, one after the other, had not started)


def test_sequential_order_gives_the_same_runs(project):
    """lockstep=False (one robot's run after the other) changes the order, not the results."""
    robots = [RobotRun(resolve(project, "drop", c, SHORT_DROP, seed=7)) for c in ("nonlinear", "linear-ls-hd")]
    a, _ = run_batch(robots, threads=1, lockstep=True)
    b, _ = run_batch(robots, threads=1, lockstep=False)
    for x, y in zip(a, b):
        assert x.ok and y.ok and len(x.result.metrics) > 20 and same_metrics(x.result.metrics, y.result.metrics)
    assert not same_metrics(a[0].result.metrics, a[1].result.metrics)      # two controllers, two results


def test_raw_parallel_rate_runs_every_process_and_sums_them():
    """The machine's physics-alone ceiling (bench --sweep's ``raw_all_cores_vs_raw_core``): every
    process compiles the model, waits at the barrier and reports; the result is their sum."""
    import math

    from scitdog_cli.backends.sim.backend import SimBackend
    from scitdog_cli.config import Project
    from scitdog_cli.studies.bench import raw_parallel_rate

    project = Project.load(ROOT)
    b = SimBackend(project.robot)
    r = raw_parallel_rate(b.mjcf_xml, 2, 2000)
    assert math.isfinite(r) and r > 0


def test_the_executor_says_how_it_runs():
    """The note a command prints before its runs: processes x threads as the groups come out."""
    from scitdog_cli.studies.executor import LocalExecutor

    two = LocalExecutor(jobs=2, batch=32, threads=1)
    assert two.describe(64).startswith("batched engine, 2 processes x 1 thread, up to 32 robots per batch")
    assert two.describe(1).startswith("batched engine, 1 process x 1 thread")    # one group: in this process
    assert LocalExecutor(jobs=1, batch=8, threads=2).describe(40).startswith("batched engine, 1 process x 2 threads")
    assert LocalExecutor(jobs=2, batch=1).describe(5) == "one process per run, 2 at a time"
    assert LocalExecutor(jobs=4, batch=1).describe(1) == "one process per run, 1 at a time"
