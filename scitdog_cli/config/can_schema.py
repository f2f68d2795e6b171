"""The CAN map (``configs/can.yaml``, ``kind: can``): validated by the CAN backend's loader.

The structural and physical checks (bus load, torque limit inside the protocol's range,
joint limits inside the motor's position range, watchdog margins, unique IDs) live with the
backend that needs them, :mod:`scitdog_cli.backends.can.config`; this is the entry point the
generic ``scitdog check`` uses.
"""
from __future__ import annotations


def load_can(path, robot=None):
    from ..backends.can.config import load_can_config

    cfg = load_can_config(path)
    if robot is not None:
        cfg.validate_for_robot(robot)
    return cfg
