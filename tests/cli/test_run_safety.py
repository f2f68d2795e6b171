"""Runs that end badly still leave a finished, indexed log that says why, and exit non-zero."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from click.testing import CliRunner
from mcap.reader import make_reader

from scitdog_cli.cli import main
from scitdog_cli.logs.reader import read_run

ROOT = Path(__file__).resolve().parents[2]


def _finished(path: Path) -> bool:
    with open(path, "rb") as f:
        return make_reader(f).get_summary() is not None


def test_divergence_stops_with_message_event_and_exit_code(tmp_path):
    res = CliRunner().invoke(main, ["run", "impact", "-c", "nonlinear", "--out", str(tmp_path), "--no-progress",
                                    "--set", "robot.sim.divergence_limit=0.5"])
    assert res.exit_code == 3, res.output
    assert "diverged" in res.output and "Traceback" not in res.output
    logs = list(tmp_path.glob("*.mcap"))
    assert len(logs) == 1 and _finished(logs[0])
    run = read_run(logs[0])
    assert not run.salvaged
    assert any(e["level_name"] == "FATAL" and "diverged" in e["message"] for e in run.events)


def _run_and_signal(tmp_path, sig):
    """A run signalled mid-way: a 120 s drop (no protocol end; ~20 s of wall time even in compiled
    segments, an impact run's protocol ends within ~2 s of wall time now)."""
    env = dict(os.environ, SCITDOG_HOME=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "scitdog_cli", "run", "drop", "-c", "nonlinear", "--no-progress",
                          "--out", str(tmp_path), "--set", "duration_s=120"],
                         env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob("*.mcap")):
        time.sleep(0.1)
    time.sleep(1.5)
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    logs = list(tmp_path.glob("*.mcap"))
    assert len(logs) == 1
    return p.returncode, err, logs[0]


def test_sigterm_finishes_the_log(tmp_path):
    code, err, log = _run_and_signal(tmp_path, signal.SIGTERM)
    assert code == 143, err
    assert "Traceback" not in err
    assert _finished(log)
    run = read_run(log)
    assert any("SIGTERM" in e["message"] for e in run.events)
    assert len(run.channels["/outer"]) > 100


def test_sigint_finishes_the_log(tmp_path):
    code, err, log = _run_and_signal(tmp_path, signal.SIGINT)
    assert code == 130, err
    assert _finished(log)
    assert any("SIGINT" in e["message"] for e in read_run(log).events)
