"""scitdog installs like any Python tool: the wheel carries the default project, runs from an
empty directory in a fresh venv and writes its outputs there; project and data directories."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_packaged():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "scitdog_cli").rglob("__init__.py")}
    assert found <= listed, f"add to pyproject.toml [tool.setuptools] packages: {sorted(found - listed)}"


def test_project_and_data_resolution(tmp_path, monkeypatch):
    from scitdog_cli.config import NotAProject, data_dir, packaged_defaults, project_root

    for v in ("SCITDOG_PROJECT", "SCITDOG_HOME", "SCITDOG_DATA"):
        monkeypatch.delenv(v, raising=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.chdir(empty)
    assert project_root() == packaged_defaults() and data_dir() == empty / "data"
    proj = tmp_path / "proj"
    (proj / "configs").mkdir(parents=True)
    (proj / "configs" / "robot.yaml").write_text("{}")
    assert project_root(proj) == proj
    monkeypatch.setenv("SCITDOG_PROJECT", str(proj))
    assert project_root() == proj
    monkeypatch.setenv("SCITDOG_PROJECT", str(empty))
    with pytest.raises(NotAProject, match="no configs/robot.yaml"):
        project_root()
    monkeypatch.delenv("SCITDOG_PROJECT")
    monkeypatch.chdir(proj)
    assert project_root() == proj                        # the cwd holds configs/
    monkeypatch.setenv("SCITDOG_DATA", str(tmp_path / "out"))
    assert data_dir() == tmp_path / "out"


def test_init_copies_the_defaults(tmp_path):
    from click.testing import CliRunner

    from scitdog_cli.cli import main
    from scitdog_cli.config import packaged_defaults

    res = CliRunner().invoke(main, ["init", str(tmp_path / "p"), "--json"])
    assert res.exit_code == 0, res.output
    src = packaged_defaults()
    for rel in ("configs/robot.yaml", "configs/controllers.yaml", "experiments/impact.yaml", "layouts/scitdog.json"):
        assert (tmp_path / "p" / rel).read_bytes() == (src / rel).read_bytes()
    res = CliRunner().invoke(main, ["init", str(tmp_path / "p")])
    assert res.exit_code == 2 and "--force" in res.output


def test_completion_lists_experiments_and_controllers(tmp_path):
    env = dict(os.environ, _SCITDOG_COMPLETE="bash_complete", COMP_WORDS="scitdog run dr", COMP_CWORD="2")
    out = subprocess.run([str(Path(sys.executable).parent / "scitdog")], env=env, cwd=ROOT, capture_output=True, text=True)
    assert "plain,drop" in out.stdout.splitlines()
    env.update(COMP_WORDS="scitdog run impact -c nonl", COMP_CWORD="4")
    out = subprocess.run([str(Path(sys.executable).parent / "scitdog")], env=env, cwd=ROOT, capture_output=True, text=True)
    assert out.stdout.splitlines() == ["plain,nonlinear"] or "plain,nonlinear" in out.stdout.splitlines()


def test_wheel_in_a_fresh_venv_runs_from_an_empty_directory(tmp_path):
    """Build the wheel, install it (no deps: those come from this venv through a .pth file, no
    download) into a new venv, and run an experiment from an empty directory."""
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "-o", str(dist), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    wheel = next(dist.glob("scitdog-*.whl"))
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # dependencies from this environment (a plain path entry: its .pth files, such as an
    # editable install of scitdog itself, are not processed, so scitdog comes from the wheel)
    (site / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
                        "-q", str(wheel)], capture_output=True, text=True, timeout=300)
    if r.returncode != 0 and "no such option: --python" in r.stderr:   # pip < 22.3
        r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                            "--target", str(site), str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SCITDOG_", "PYTHONPATH"))}
    before = sorted(p.relative_to(site) for p in (site / "scitdog_cli").rglob("*") if "__pycache__" not in p.parts)
    where = subprocess.run([str(py), "-c", "import scitdog_cli, scitdog_cli.config as c; "
                                          "print(scitdog_cli.__file__); print(c.packaged_defaults())"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert where[0].startswith(str(site)) and where[1] == str(site / "scitdog_cli" / "defaults")
    r = subprocess.run([str(env_dir / "bin" / "scitdog"), "run", "pi_torque", "--ci", "--json"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    log = Path(json.loads(r.stdout)["log"])
    assert log.parent == work / "data" / "runs" and log.is_file()
    after = sorted(p.relative_to(site) for p in (site / "scitdog_cli").rglob("*") if "__pycache__" not in p.parts)
    assert after == before                                # nothing written into site-packages
    assert sorted(p.name for p in work.iterdir()) == ["data"]


def test_constraints_pin_only_released_dependencies():
    """constraints.txt (the README's first command) holds exact pins of other packages only: a
    line for scitdog itself (``scitdog @ file:///...``, what ``pip freeze`` gives for a
    non-editable install of the checkout) makes pip refuse the install of ``.[test]``."""
    import re

    lines = [ln.strip() for ln in (ROOT / "constraints.txt").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert lines
    bad = [ln for ln in lines if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*==[A-Za-z0-9.+!-]+", ln)]
    assert bad == []
    assert not [ln for ln in lines if re.match(r"(scitdog|pip)==", ln, re.I)]
