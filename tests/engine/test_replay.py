"""Reading real run logs back: reader, replay metrics == run metrics, salvage of a killed run, rerun.

Runs are short (``duration_s`` overridden) and shared per module. The killed run is a real
``run_experiment`` in a subprocess stopped with SIGKILL (no footer, no summary): replay must
salvage it and write an indexed copy that mcap's own indexed reader accepts.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import QUICK_IMPACT
from mcap.reader import make_reader

from scitdog_cli.cli import main
from scitdog_cli.config import Project
from scitdog_cli.engine.run import run_experiment
from scitdog_cli.logs.reader import read_run

REPO = Path(__file__).resolve().parents[2]
PEAK = 500.0


@pytest.fixture(scope="module")
def project():
    return Project.load(REPO)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def impact(project, runs):
    ov = [*QUICK_IMPACT, ("inputs.peak_N", PEAK)]
    return run_experiment(project, "impact", "linear-hs-ld", overrides=ov, out_dir=runs, progress=False)


@pytest.fixture(scope="module")
def impact_k900(runs):
    """The same run made with other gains: `--set controller.stiffness.k=900`."""
    ov = [*QUICK_IMPACT, ("inputs.peak_N", PEAK), ("controller.stiffness.k", 900)]
    p = Project.load(REPO, overrides=ov)
    return run_experiment(p, "impact", "linear-hs-ld", overrides=ov, out_dir=runs, progress=False)


def cli(*args):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return r


def cli_json(*args, code=0):
    r = cli(*args, "--json")
    assert r.exit_code == code, r.output
    return json.loads(r.stdout)


def same(a, b) -> bool:
    if a is None or b is None:  # JSON turns NaN into null
        return (a is None or (isinstance(a, float) and math.isnan(a))) and (b is None or (isinstance(b, float) and math.isnan(b)))
    return a == b


# ------------------------------------------------------------------------------- reader
def test_reader_on_real_log(impact):
    run = read_run(impact.log)
    assert not run.salvaged
    assert {"/outer", "/truth", "/inner"} <= set(run.channels)
    n = int(round(impact.duration_s * 1000))
    assert 0.9 < impact.duration_s < 1.6          # the protocol ended it: push start + 0.7 s
    outer, truth, inner = run["/outer"], run["/truth"], run["/inner"]
    assert len(outer) == n and len(truth) == n and len(inner) == 5 * n
    assert outer.q_motor.shape == (n, 12) and outer.k_vs.shape == (n, 4) and outer.imu_quat.shape == (n, 4)
    assert truth.tau_wire.shape == (n, 4) and truth.com.shape == (n, 3)
    np.testing.assert_allclose(outer.t_s.ravel(), np.arange(n) * 1e-3, atol=1e-12)
    # log time = t0 + sim time, also in the payload
    np.testing.assert_allclose(outer.t_s.ravel(), (outer.log_time_ns - run.t0_epoch_ns) * 1e-9, atol=1e-9)
    assert np.all(np.diff(inner.log_time_ns) > 0)
    # the constant gains of linear-hs-ld (1000 N/m commanded through eq. (10) wire compensation)
    assert np.all(outer.k_d == 50.0)
    assert np.all((outer.k_vs > 1000.0) & (outer.k_vs < 1010.0))
    # counts agree with mcap's own indexed reader (independent of scitdog's reader)
    with open(impact.log, "rb") as f:
        s = make_reader(f).get_summary()
    counts = {s.channels[c].topic: k for c, k in s.statistics.channel_message_counts.items()}
    for topic in ("/outer", "/truth", "/inner"):
        assert counts[topic] == len(run[topic])
    meta = run.metadata["scitdog.run"]
    assert meta["config_hash"] == impact.config_hash
    assert meta["experiment"] == "impact" and meta["controller"] == "linear-hs-ld"
    cfg = json.loads(run.metadata["scitdog.config"]["controller"])
    assert cfg["stiffness"] == {"type": "constant", "k": 1000.0}
    msgs = [e["message"] for e in run.events]
    assert msgs[0].startswith("start: impact / linear-hs-ld") and msgs[-1] == "end of run"
    assert "configs/robot.yaml" in run.attachments
    assert run.transforms


# ------------------------------------------------------------------------------- replay
def test_replay_reproduces_run_metrics(impact):
    out = cli_json("replay", impact.log)
    assert out["experiment"] == impact.experiment == "impact"
    assert out["controller"] == impact.controller == "linear-hs-ld"
    assert out["duration_s"] == pytest.approx(impact.duration_s, abs=1e-9) and out["max_duration_s"] == 1.6
    assert out["config_hash"] == impact.config_hash
    assert out["params"] == impact.params == {"peak": PEAK}
    assert set(out["metrics"]) == set(impact.metrics)
    for k, v in impact.metrics.items():
        assert same(out["metrics"][k], v), (k, out["metrics"][k], v)
    assert {k: c["pass"] for k, c in out["criteria"].items()} == {k: c["pass"] for k, c in impact.criteria.items()}
    assert out["complete"] and not out["salvaged"]
    assert out["channels"]["/outer"]["messages"] == int(round(impact.duration_s * 1000))
    assert any(e["message"] == "end of run" for e in out["events"])
    assert out["config"]["controller"]["damping"] == {"type": "constant", "k": 50.0}
    # human output names the run and its metrics
    r = cli("replay", impact.log)
    assert r.exit_code == 0 and "knee_load_avg_peak_Nm" in r.stdout and "linear-hs-ld" in r.stdout


def test_replay_plot_writes_pngs(impact, tmp_path):
    out = cli_json("replay", impact.log, "--plot", tmp_path / "figs")
    assert len(out["figures"]) == 2
    for f in out["figures"]:
        data = Path(f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


# -------------------------------------------------------------------------------- rerun
def test_rerun_untouched_log_has_no_difference(impact):
    out = cli_json("replay", impact.log, "--rerun")
    rr = out["rerun"]
    assert rr["passed"] and rr["differing"] == [] and rr["ticks"] == int(round(impact.duration_s * 1000))
    compared = {s["name"]: s for s in rr["signals"] if s["status"] == "compared"}
    assert {"tau_ref", "tau_spring", "tau_damper", "tau_ff", "k_vs", "k_d", "dq_load_est", "f_task"} <= set(compared)
    assert all(s["max_abs_diff"] == 0.0 for s in compared.values())  # bit-for-bit
    assert "tau_applied" in rr["not_compared"] and "q_motor" in rr["inputs"]


def test_rerun_other_gains_shows_the_difference(impact, impact_k900):
    # the k=900 log, rerun with the named controller (k=1000): exit code 1, the spring differs
    r = cli("replay", impact_k900.log, "--rerun", "--controller", "linear-hs-ld", "--json")
    assert r.exit_code == 1, r.output
    rr = json.loads(r.stdout)["rerun"]
    assert not rr["passed"] and rr["controller"] == "linear-hs-ld"
    sig = {s["name"]: s for s in rr["signals"]}
    for name in ("tau_spring", "tau_ref", "k_vs"):
        assert not sig[name]["pass"] and sig[name]["max_abs_diff"] > 1e-3, name
    assert 100.0 < sig["k_vs"]["max_abs_diff"] < 110.0  # 1000 vs 900 N/m, both wire-compensated
    assert sig["k_d"]["pass"] and sig["tau_damper"]["max_abs_diff"] >= 0.0
    # the same log against its own logged config: identical
    assert cli_json("replay", impact_k900.log, "--rerun")["rerun"]["passed"]
    # and the untouched log rerun with changed gains differs too (human table, exit code 1)
    r = cli("replay", impact.log, "--rerun", "--set", "controller.stiffness.k=900")
    assert r.exit_code == 1 and "DIFFERS" in r.stdout and "tau_spring" in r.stdout


def test_rerun_tracking_and_pi_torque_logs(project, runs):
    """The other controllers the runner builds: delayed radial sine and the torque sine."""
    s = run_experiment(project, "sine_tracking", "nonlinear-500-500", overrides=[("duration_s", 1.1)],
                       out_dir=runs, progress=False)
    rr = cli_json("replay", s.log, "--rerun")["rerun"]
    assert rr["passed"], rr["differing"]
    p = run_experiment(project, "pi_torque", None, overrides=[("duration_s", 0.3)], out_dir=runs, progress=False)
    out = cli_json("replay", p.log, "--rerun")
    assert out["rerun"]["passed"] and out["type"] == "pi_torque"
    for k, v in p.metrics.items():
        assert same(out["metrics"][k], v), k


def test_replay_errors_are_one_line(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    r = CliRunner().invoke(main, ["replay", str(bad)])
    assert r.exit_code != 0 and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["replay", str(tmp_path / "missing.mcap")])
    assert r.exit_code != 0 and "no such file" in r.output


# ------------------------------------------------------------------------------ salvage
# a 30 s drop: no protocol end, so the run is still going when it is killed (compiled segments
# run it at ~6x real time)
KILL_SCRIPT = textwrap.dedent("""
    import sys
    from pathlib import Path
    from scitdog_cli.config import Project
    from scitdog_cli.engine.run import run_experiment
    p = Project.load(Path(sys.argv[1]))
    run_experiment(p, "drop", "nonlinear", overrides=[("duration_s", 30.0)], out_path=Path(sys.argv[2]),
                   progress=False)
""")


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("killed") / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(REPO), str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 60
        while time.time() < deadline:  # a few flushed chunks (flush every 0.25 s of sim time)
            if path.exists() and path.stat().st_size > 3_500_000:
                break
            if proc.poll() is not None:
                pytest.fail(f"run ended early: {proc.stderr.read().decode()}")
            time.sleep(0.05)
        else:
            pytest.fail("the run did not write its log")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return path


def test_killed_run_is_salvaged_by_replay(killed_log, tmp_path):
    copy = tmp_path / "indexed.mcap"
    out = cli_json("replay", killed_log, "--salvage-to", copy, "--rerun")
    assert out["salvaged"] and not out["complete"]
    assert out["warnings"] and "unfinished" in out["warnings"][0]
    assert out["experiment"] == "drop" and out["controller"] == "nonlinear" and out["duration_s"] == 30.0
    n = out["channels"]["/outer"]["messages"]
    assert 200 < n < 30_000 and 0 < out["logged_duration_s"] < 30.0
    assert out["rerun"]["passed"]  # the salvaged observations still reproduce the commands
    # the copy is a finished, indexed file: mcap's indexed reader and ours without salvage
    assert out["salvage_copy"]["path"] == str(copy) and out["salvage_copy"]["messages"] > 0
    with open(copy, "rb") as f:
        s = make_reader(f).get_summary()
    assert s is not None and s.chunk_indexes
    run = read_run(copy, salvage=False)
    assert len(run["/outer"]) == n and not run.salvaged
    assert "scitdog.salvage" in run.metadata
    again = cli_json("replay", copy)
    assert not again["salvaged"] and again["channels"]["/outer"]["messages"] == n
    # the prompt-free flag writes <name>.salvaged.mcap beside the file
    r = cli("replay", killed_log, "--salvage")
    assert r.exit_code == 0
    assert killed_log.with_name("killed.salvaged.mcap").exists()
