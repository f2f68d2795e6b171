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


def robot_modified(**changes):
    """``robot_ns()`` with fields replaced by dotted path: ``robot_modified(**{"motor.B_m": [0, 0, 0]})``."""
    r = robot_ns()
    for path, v in changes.items():
        *head, last = path.split(".")
        o = r
        for h in head:
            o = getattr(o, h)
        setattr(o, last, v)
    return r


# homogeneous transforms for independent forward-kinematics references
def rot_x(a):
    import numpy as np

    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_y(a):
    import numpy as np

    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def trans(x, y, z):
    import numpy as np

    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


#: A short impact run for tests: push once the robot moves slower than 20 mm/s (not the default
#: 2 mm/s, which takes up to 2 s), end 0.7 s after it: the whole run takes ~1.0-1.2 s.
QUICK_IMPACT = [("inputs.settle_s", 0.3), ("inputs.settle_com_speed_mps", 0.02), ("inputs.landing_window_s", 0.4),
                ("inputs.settle_joint_speed_radps", 0.3), ("inputs.after_push_s", 0.7), ("duration_s", 1.6)]


def same_metrics(a: dict, b: dict) -> bool:
    """Equal metric dicts, NaN equal to NaN (and to None, as JSON writes it)."""
    import math

    def norm(v):
        return float("nan") if v is None else v

    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = norm(a[k]), norm(b[k])
        if not (x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def mit_ranges():
    """configs/can.yaml's MIT ranges (its mini-cheetah preset: bgkatz T = +-I_MAX*KT*GR = +-40 Nm)."""
    from scitdog_cli.backends.can import mit

    return mit.MitRanges(-12.5, 12.5, -65.0, 65.0, 0.0, 500.0, 0.0, 5.0, -40.0, 40.0)


def assert_bounded_stop(run, n_motors: int = 12):
    """The CAN backend's bounded stop, read from a log's ``/can/tx`` frames: per motor (bus, id)
    the last frame sent is exit-motor-mode and the one before it a zero-torque, zero-gain
    command."""
    from scitdog_cli.backends.can import mit

    c = run.channels["/can/tx"]
    seen: dict = {}
    for b, a, d in zip(c["bus"].astype(int), c["arbitration_id"].astype(int), c["data"]):
        seen.setdefault((b, a), []).append(bytes(d))
    assert len(seen) == n_motors
    for key, seq in seen.items():
        assert seq[-1] == mit.EXIT_MOTOR_MODE, key
        p, v, kp, kd, t = mit.unpack_command(seq[-2], mit_ranges())
        assert kp == 0 and kd == 0 and abs(t) < 0.01, (key, kp, kd, t)
