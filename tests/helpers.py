"""Shared test helpers: the repository's own config files, found relative to this checkout."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def robot_ns():
    """configs/robot.yaml through the real validator, as a mutable attribute namespace
    (tests change single fields; lists stay lists)."""
    from scitdog_cli.config.schema import load_robot
    from scitdog_cli.config.spec import to_plain

    d = to_plain(load_robot(CONFIGS / "robot.yaml"))
    return json.loads(json.dumps(d), object_hook=lambda x: SimpleNamespace(**x))
