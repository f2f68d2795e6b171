"""Configuration: where the YAML files live, loading, overrides and controller-name resolution."""
from __future__ import annotations

import copy
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError, ScitdogError, UnknownName
from .schema import (
    CONTROLLER,
    CONTROLLERS,
    ROBOT,
    check_controllers,
    check_robot,
    load_controllers,
    load_experiment,
    load_robot,
    read_yaml,
    to_plain,
    validate_experiment,
)

#: Environment variables: the project directory (configs/, experiments/) and the output directory.
PROJECT_ENV = "SCITDOG_PROJECT"
LEGACY_PROJECT_ENV = "SCITDOG_HOME"   # the older name, still honoured
DATA_ENV = "SCITDOG_DATA"


class NotAProject(ScitdogError):
    """``--project`` / ``$SCITDOG_PROJECT`` names a directory without configs/robot.yaml."""

    exit_code = 2


def _is_project(d: Path) -> bool:
    return (d / "configs" / "robot.yaml").is_file()


def packaged_defaults() -> Path:
    """The default project shipped with scitdog: ``scitdog_cli/defaults`` inside an installed
    wheel (configs/, experiments/, layouts/ are packaged there), or the source checkout's top
    level when running from one (``pip install -e .``)."""
    pkg = Path(__file__).resolve().parents[1]
    for d in (pkg / "defaults", pkg.parent):
        if _is_project(d):
            return d
    raise ScitdogError(f"scitdog's default configs are missing from {pkg / 'defaults'} (broken install?)")


def project_root(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The directory holding ``configs/`` and ``experiments/``, in this order:

    ``explicit`` (``scitdog --project DIR``), ``$SCITDOG_PROJECT`` (or the older ``$SCITDOG_HOME``),
    the current directory if it has ``configs/robot.yaml``, else the packaged defaults
    (:func:`packaged_defaults`; ``scitdog init DIR`` copies them out for editing).
    """
    for src, val in (("--project", explicit), (f"--project or ${PROJECT_ENV}", os.environ.get(PROJECT_ENV)),
                     (f"${LEGACY_PROJECT_ENV}", os.environ.get(LEGACY_PROJECT_ENV))):
        if val:
            d = Path(val).expanduser()
            if not _is_project(d):
                raise NotAProject(f"{src} {d}: not a scitdog project (no configs/robot.yaml there; "
                                   f"create one with `scitdog init {d}`)")
            return d
    cwd = Path.cwd()
    if _is_project(cwd):
        return cwd
    return packaged_defaults()


def data_dir(explicit: str | os.PathLike[str] | None = None) -> Path:
    """Where outputs go (``runs/``, ``reports/``, ``sweeps/`` below it): ``explicit``, else
    ``$SCITDOG_DATA``, else ``data/`` in the current directory: never inside the installed
    package or a source checkout the user is not working in."""
    if explicit:
        return Path(explicit).expanduser()
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    return Path.cwd() / "data"


def configs_dir() -> Path:
    return project_root() / "configs"


def experiments_dir() -> Path:
    return project_root() / "experiments"


def parse_override(item: str) -> tuple[str, Any]:
    """``key.path=value`` with the value read as YAML (so ``1e3``, ``true``, ``[1, 2]`` work)."""
    if "=" not in item:
        raise ScitdogError(f"--set {item!r}: expected key=value (e.g. --set inputs.peak_N=800)")
    key, _, raw = item.partition("=")
    from .schema import YamlLoader

    try:
        value = yaml.load(raw, Loader=YamlLoader) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def apply_override(data: dict, key: str, value: Any, file: str) -> None:
    parts = key.split(".")
    node = data
    for i, p in enumerate(parts[:-1]):
        if not isinstance(node, dict) or p not in node or not isinstance(node[p], dict):
            if isinstance(node, dict) and p not in node:
                node[p] = {}
            else:
                raise ConfigError(file, ".".join(parts[: i + 1]), "expected a mapping to set a key in (--set)")
        node = node[p]
    node[parts[-1]] = value


def config_hash(obj: Any) -> str:
    """Stable short hash of a resolved config (used to name and reuse runs)."""
    blob = json.dumps(to_plain(obj), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


@dataclass
class Project:
    """Everything loaded and validated: robot, controllers, experiment files."""

    root: Path
    robot: Any
    controllers: Any
    robot_raw: dict
    controllers_raw: dict

    @property
    def data_dir(self) -> Path:
        """Output directory (``data_dir()``: ``$SCITDOG_DATA`` or ``./data``), not below ``root``."""
        return data_dir()

    @classmethod
    def load(cls, root: Path | None = None, overrides: Sequence[tuple[str, Any]] = ()) -> Project:
        root = Path(root) if root else project_root()
        rpath, cpath = root / "configs" / "robot.yaml", root / "configs" / "controllers.yaml"
        robot_raw, ctrl_raw = read_yaml(rpath), read_yaml(cpath)
        robot_raw = copy.deepcopy(robot_raw)
        for k, v in overrides:
            if k.startswith("robot."):
                apply_override(robot_raw, k[len("robot."):], v, f"--set {k}")
        robot = ROBOT.check(robot_raw, "", str(rpath))
        check_robot(robot, str(rpath))
        controllers = CONTROLLERS.check(ctrl_raw, "", str(cpath))
        check_controllers(controllers, str(cpath))
        return cls(root, robot, controllers, robot_raw, ctrl_raw)

    # ------------------------------------------------------------------ experiments
    def experiment_files(self) -> dict[str, Path]:
        d = self.root / "experiments"
        return {p.stem: p for p in sorted(d.glob("*.yaml"))}

    def experiment_path(self, name: str) -> Path:
        p = Path(name)
        if p.suffix in (".yaml", ".yml") and p.exists():
            return p
        files = self.experiment_files()
        if name not in files:
            raise UnknownName(f"unknown experiment {name!r}; available: {', '.join(files)} (or a path to a YAML file)")
        return files[name]

    def experiment(self, name: str, overrides: Sequence[tuple[str, Any]] = ()):
        path = self.experiment_path(name)
        data = copy.deepcopy(read_yaml(path))
        for k, v in overrides:
            if k.startswith(("robot.", "controller.")):
                continue
            apply_override(data, k, v, str(path))
        return validate_experiment(data, str(path)), data

    # ------------------------------------------------------------------ controllers
    def resolve_controllers(self, names: list[str], experiment_type: str) -> list[str]:
        """Expand groups (``linear`` = the linear controllers of this experiment) and check names."""
        out: list[str] = []
        for name in names:
            for n in [s for s in name.split(",") if s]:
                grp = self.controllers.groups.get(n)
                if grp is not None and experiment_type in grp:
                    members = list(grp[experiment_type])
                elif n in self.controllers.controllers:
                    members = [n]
                elif grp is not None:
                    raise UnknownName(f"group {n!r} defines no controllers for experiment type {experiment_type!r}")
                else:
                    known = ", ".join(list(self.controllers.controllers) + list(self.controllers.groups))
                    raise UnknownName(f"unknown controller {n!r}; known controllers and groups: {known}")
                out.extend(m for m in members if m not in out)
        return out

    def controller(self, name: str, overrides: Sequence[tuple[str, Any]] = ()):
        """The named controller config, with ``controller.*`` overrides applied and re-validated."""
        raw = copy.deepcopy(self.controllers_raw["controllers"][name])
        for k, v in overrides:
            if k.startswith("controller."):
                apply_override(raw, k[len("controller."):], v, f"--set {k}")
        return CONTROLLER.check(raw, f"controllers.{name}", str(self.root / "configs" / "controllers.yaml"))


__all__ = ["Project", "project_root", "packaged_defaults", "data_dir", "configs_dir", "experiments_dir",
           "parse_override", "PROJECT_ENV", "DATA_ENV",
           "config_hash", "load_robot", "load_controllers", "load_experiment", "to_plain"]
