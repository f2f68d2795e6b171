"""Errors that name the right thing (issue 24, points 4 and 8): an override refused by the
controller or experiment it reached says so (not a file inside the package), says what would
have worked, --grid lists what the swept objects hold, and every unknown name gets the close
ones (difflib), each name once."""
from __future__ import annotations

import pytest
from click.testing import CliRunner

from scitdog_cli.cli import main
from scitdog_cli.errors import close_matches, did_you_mean, known_list


def _err(*args) -> tuple[int, str]:
    res = CliRunner().invoke(main, list(args))
    lines = [line for line in res.output.splitlines() if line.startswith("scitdog: error: ")]
    assert len(lines) == 1, res.output
    assert "Traceback" not in res.output
    return res.exit_code, lines[0][len("scitdog: error: "):]


def test_close_matches_known_answers():
    names = ["linear-hs-ld", "nonlinear", "linear", "nonlinear", "paper"]
    assert close_matches("nonlinaer", names)[0] == "nonlinear"
    assert close_matches("NONLINEAR", names) == ["nonlinear", "linear"]
    assert close_matches("zzz", names) == []
    assert did_you_mean("imapct", ["impact", "drop"]) == " (did you mean 'impact'?)"
    assert did_you_mean("qqq", ["impact"]) == ""
    assert known_list(["a", "b", "a", "c"]) == "a, b, c"


def test_unknown_controller_suggests_the_close_one_and_lists_each_name_once():
    code, msg = _err("run", "impact", "-c", "nonlinaer")
    assert code == 2
    assert msg.startswith("unknown controller 'nonlinaer' (did you mean 'nonlinear'")
    listed = msg.split("known controllers and groups: ", 1)[1].split(", ")
    assert len(listed) == len(set(listed)) and "nonlinear" in listed and "linear" in listed


@pytest.mark.parametrize("args, start", [
    (["run", "imapct"], "unknown experiment 'imapct' (did you mean 'impact'?)"),
    (["stability", "nonlinar"], "unknown controller 'nonlinar' (did you mean 'nonlinear'"),
    (["sweep", "impact", "--grid", "k_vs=500,600", "--base", "linaer-hs-ld"],
     "unknown base controller 'linaer-hs-ld' (did you mean 'linear-hs-ld'"),
    (["run", "impact", "--set", "inputs.profile=halfsine"],
     "--set inputs.profile=halfsine: experiment 'impact' (type impact, impact.yaml): inputs.profile: expected one of "
     "'half_sine', 'rect', got 'halfsine' (did you mean 'half_sine'?)"),
])
def test_unknown_names_get_close_matches(args, start):
    code, msg = _err(*args)
    assert code == 2 and msg.startswith(start), msg


def test_unknown_command_gets_a_suggestion():
    res = CliRunner().invoke(main, ["replya"])
    assert res.exit_code == 2 and "No such command 'replya' (did you mean 'replay'?)" in res.output


def test_unknown_column_gets_a_suggestion(tmp_path):
    code, msg = _err("run", "pi_torque", "--ci", "--no-progress", "--out", str(tmp_path), "--columns",
                     "torque_gain,torque_err_rms")
    assert code == 2 and msg.startswith("--columns: unknown metric 'torque_err_rms' (did you mean 'torque_err_rms_Nm'")


def test_a_controller_override_names_what_it_reached_and_what_works():
    """The README's `--set controller.damping.k=80` on the default impact run: the nonlinear
    controller's damping is an erf schedule (k1, k2, kc); the linear ones take it."""
    code, msg = _err("run", "impact", "--set", "controller.damping.k=80")
    assert code == 2
    assert msg.startswith("--set controller.damping.k=80: controller override: reached 5 controllers "
                          "(nonlinear, linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd); nonlinear: "
                          "controller.damping.k: unknown key (did you mean ")
    assert "(expected one of: type, k1, k2, kc)" in msg and "nonlinear's damping is a schedule of type erf" in msg
    assert "it applies to linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd" in msg
    assert "--set 'controller.damping={type: constant, k: VALUE}'" in msg
    assert "site-packages" not in msg and "controllers.yaml" not in msg
    # what the message says works does work: the linear controllers take it
    res = CliRunner().invoke(main, ["run", "impact", "-c", "linear-hs-ld", "--set", "controller.damping.k=80",
                                    "--set", "duration_s=0.01", "--no-progress", "--json"])
    assert res.exit_code == 0, res.output


def test_an_experiment_override_names_the_experiment_and_where_the_key_exists():
    code, msg = _err("run", "all", "--ci", "--set", "inputs.peak_N=800")
    assert code == 2
    assert msg.startswith("--set inputs.peak_N=800: experiment 'bound' (type gait, bound.yaml): inputs.peak_N: "
                          "unknown key")
    assert msg.endswith("; the override applies to: impact")
    code, msg = _err("run", "pi_torque", "--set", "inputs.freq=20")
    assert "inputs.freq: unknown key (did you mean 'freq_hz'?)" in msg and msg.endswith("no experiment has that key")
    code, msg = _err("run", "impact", "--set", "robot.wire.K_ww=2000")
    assert code == 2 and msg.startswith("--set robot.wire.K_ww=2000: robot (robot.yaml): robot.wire.K_ww: unknown key "
                                        "(did you mean 'K_w'?)")


def test_grid_names_list_the_swept_objects_keys():
    code, msg = _err("sweep", "impact", "--grid", "kvs=500:1000:3")
    assert code == 2
    assert msg.startswith("--grid kvs: nothing to sweep by that name (did you mean 'k_vs'?); the grid takes the base "
                          "controller linear-hs-ld's gains k_vs (its stiffness as a constant, N/m; now constant k=1000) "
                          "and k_d (its damping as a constant, N s/m; now constant k=50)")
    assert "inputs.peak_N" in msg and "controller.damping.k" in msg
    code, msg = _err("sweep", "impact", "--grid", "inputs.peek_N=1,2")
    assert msg.startswith("--grid inputs.peek_N: nothing to sweep by that name (did you mean 'inputs.peak_N'")
