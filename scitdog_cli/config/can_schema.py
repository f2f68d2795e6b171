"""The CAN map (``configs/can.yaml``, ``kind: can``) in the project's one schema.

:data:`CAN` is the map's structure as a :mod:`.spec` tree (every key, its type, range and
default), and the functions below are the cross-field checks that need nothing but the
validated tree (and the robot config): unique bus names and channels, each joint once, unique
CAN ids per bus, the reply window and the timing inside the period, the host detecting a lost
motor before the firmware watchdog fires, the stop sequence fitting its time bound, the damping
gain and the velocity limit inside the motors' ranges, the robot's rate, torque and joint limits.

A motor entry inherits every key it does not set: its own value wins over its bus's
``protocol`` and that over ``motor_defaults`` (``ranges`` are inherited range by range).
:func:`validate_can` returns the tree with every motor resolved, in file order.

The checks that need a motor protocol's own tables (which ranges it needs, the reply lengths it
sends, the torque limit inside its T range, the key its replies are routed by, the bus's wire
time per cycle) belong to the protocols, which live in the CAN backend
(:mod:`scitdog_cli.backends.can.config` runs them after this module's checks). This module
never imports the backends: the layers point one way.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import JOINT_NAMES
from ..errors import ConfigError
from .spec import POS, AnyOf, Bool, Int, Interval, List, Map, Num, Obj, Raw, Str

__all__ = [
    "CAN", "BITRATES", "MOTOR_KEYS", "validate_can", "check_can_map", "check_can_margins",
    "check_can_robot", "load_can",
]

#: CAN 2.0 bitrates the map accepts (bit/s)
BITRATES = (125_000, 250_000, 500_000, 1_000_000)


# the keys a motor inherits from motor_defaults (default None: "not set here")
_INHERITED = {
    "protocol": Str(nonempty=True, default=None),          # a registered protocol plugin name
    "direction": Int(choices=(1, -1), default=None),       # +1: joint angle grows with the motor's
    "zero_offset_rad": Num(lo=-2 * math.pi, hi=2 * math.pi, unit="rad", default=None),
    "gear_ratio": Num(**POS, hi=1000.0, default=None),      # motor units per joint unit
    "torque_limit_Nm": Num(**POS, hi=1000.0, unit="Nm", default=None),
    # firmware scaling ranges, motor units (which ones a protocol needs: the protocol checks)
    "ranges": Map(value=Interval(unit="motor units"), key_pattern=r"^[a-z][a-z0-9_]*$", default=None),
    "reply_effort": Str(choices=("torque", "current"), default=None),
    "reply_dlc": Int(lo=0, hi=8, default=None),              # None: the protocol's default length
}
#: the keys of ``motor_defaults`` (and the inheritable keys of a motor entry)
MOTOR_KEYS = tuple(_INHERITED)
# keys that may stay unset after inheritance, and their value then
_OPTIONAL = {"reply_effort": "torque", "reply_dlc": None}

BUS = Obj(name="CanBus", fields={
    "name": Str(nonempty=True),
    "interface": Str(nonempty=True),                        # python-can interface name
    "channel": AnyOf(options=(Str(nonempty=True), Int(lo=0, hi=0xFFFF))),   # can0 (or 0: some interfaces)
    "bitrate": Int(choices=BITRATES),
    "options": Map(value=Raw(), key_pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", default={}),  # to can.Bus()
    "protocol": Str(nonempty=True, default=None),           # default protocol of this bus's motors
    "restart_ms": Int(lo=0, hi=60_000, default=100),        # SocketCAN restart-ms after bus-off
    "txqueuelen": Int(lo=1, hi=100_000, default=10),        # SocketCAN TX queue length
})

MOTOR_DEFAULTS = Obj(name="CanMotorDefaults", fields=dict(_INHERITED), default={})

MOTOR = Obj(name="CanMotor", fields={
    "joint": Str(choices=JOINT_NAMES),
    "bus": Str(nonempty=True),                              # a bus name (checked against buses)
    "id": Int(lo=1, hi=0x7FF),                              # 11-bit CAN id
    **_INHERITED,
})

SAFETY = Obj(name="CanSafety", fields={
    "max_missed_replies": Int(lo=1, hi=1000),
    "reply_window_s": Num(**POS, unit="s"),                 # and below the period (check_can_map)
    "watchdog_s": Num(**POS, hi=10.0, unit="s"),
    "soft_start_s": Num(lo=0.0, hi=60.0, unit="s"),
    "fault_mode": Str(choices=("damping", "zero")),
    "damping_kd": Num(lo=0.0, hi=100.0, unit="Nm s/rad"),
    "fault_damping_s": Num(lo=0.0, hi=10.0, unit="s"),
    "joint_limit_mode": Str(choices=("zero", "damping")),
    "position_fault_margin_rad": Num(lo=0.0, hi=1.0, unit="rad"),
    "max_velocity_radps": Num(**POS, hi=1000.0, unit="rad/s"),
    "max_position_jump_rad": Num(**POS, hi=10.0, unit="rad"),
    "max_temperature_C": Num(**POS, hi=200.0, unit="degC"),
    "send_timeout_s": Num(**POS, hi=0.1, unit="s"),
    "shutdown_timeout_s": Num(**POS, hi=10.0, unit="s"),
    "stop_repeats": Int(lo=1, hi=10),
    "max_kp": Num(lo=0.0, hi=10_000.0, unit="Nm/rad"),
    "max_kd": Num(lo=0.0, hi=100.0, unit="Nm s/rad"),
    "bus_restart_s": Num(lo=0.0, hi=10.0, unit="s", default=0.3),
})

PREFLIGHT = Obj(name="CanPreflight", fields={
    "timeout_s": Num(**POS, hi=5.0, unit="s"),
    "attempts": Int(lo=1, hi=20),
    "margin_rad": Num(lo=0.0, hi=1.0, unit="rad"),
    "max_velocity_radps": Num(**POS, hi=100.0, unit="rad/s"),
    "scan_max_id": Int(lo=0, hi=0x7FF),
})

TIMING = Obj(name="CanTiming", fields={
    "pace": Bool(),
    "spin_s": Num(lo=0.0, unit="s"),                        # and at most the period
    "late_tolerance_s": Num(**POS, unit="s"),               # and at most the period
    "stats_capacity": Int(lo=100, hi=100_000_000),
})

CAN = Obj(name="CanMap", fields={
    "kind": Str(choices=("can",), default="can"),
    "rate_hz": Num(**POS, hi=10_000.0, unit="Hz"),
    "master_id": Int(lo=0, hi=0x7FF),
    "buses": List(item=BUS, min_length=1),
    "motor_defaults": MOTOR_DEFAULTS,
    "motors": List(item=MOTOR),
    "safety": SAFETY,
    "preflight": PREFLIGHT,
    "timing": TIMING,
})


# ------------------------------------------------------------------------------ inheritance
def _resolve_motor(m, i: int, defaults, bus_protocols: Mapping[str, str | None], file: str):
    """Motor entry ``i`` with every unset key taken from its bus (protocol) or motor_defaults."""
    out: dict[str, Any] = {}
    for k in MOTOR_KEYS:
        own, dflt = getattr(m, k), getattr(defaults, k)
        if k == "protocol" and bus_protocols.get(m.bus) is not None:
            dflt = bus_protocols[m.bus]
        v: Any          # the key's value: a mapping of ranges, a string, a number
        if k == "ranges":
            # motor_defaults' ranges, each range overridden by the motor's own
            v = {**(dflt or {}), **(own or {})} or None
        else:
            v = own if own is not None else dflt
        if v is None:
            if k not in _OPTIONAL:
                raise ConfigError(file, f"motors[{i}].{k}",
                                  f"missing (expected {_INHERITED[k].describe()}, in the motor or in motor_defaults)")
            v = _OPTIONAL[k]
        out[k] = v
    return dataclasses.replace(m, **out)


def validate_can(data: Any, file: str = "<can config>"):
    """The CAN map checked against :data:`CAN`, motors resolved (file order), and the
    protocol-independent cross-field checks (:func:`check_can_map`) passed. Raises ConfigError."""
    tree = CAN.check(data, "", file)
    bus_protocols = {b.name: b.protocol for b in tree.buses}
    motors = tuple(_resolve_motor(m, i, tree.motor_defaults, bus_protocols, file)
                   for i, m in enumerate(tree.motors))
    tree = dataclasses.replace(tree, motors=motors)
    check_can_map(tree, file)
    return tree


# ------------------------------------------------------------------------------ cross-field checks
def check_can_map(tree, file: str) -> None:
    """Checks across keys of a validated, resolved tree (see :func:`validate_can`)."""
    names = [b.name for b in tree.buses]
    if len(set(names)) != len(names):
        raise ConfigError(file, "buses", f"expected unique bus names, got {names}")
    chans = [(b.interface, str(b.channel)) for b in tree.buses]
    if len(set(chans)) != len(chans):
        raise ConfigError(file, "buses", "expected each bus on its own interface/channel")
    for i, b in enumerate(tree.buses):
        if "can_filters" in b.options:
            raise ConfigError(file, f"buses[{i}].options.can_filters",
                              "expected no can_filters (the backend sets receive filters for the configured ids)")
    seen_j: dict[str, int] = {}
    seen_id: dict[tuple[str, int], str] = {}
    for i, m in enumerate(tree.motors):
        if m.bus not in names:
            raise ConfigError(file, f"motors[{i}].bus", f"expected one of {', '.join(names)}, got {m.bus!r}")
        if m.joint in seen_j:
            raise ConfigError(file, f"motors[{i}].joint",
                              f"expected each joint once; {m.joint} is also motors[{seen_j[m.joint]}]")
        seen_j[m.joint] = i
        if (m.bus, m.id) in seen_id:
            raise ConfigError(file, f"motors[{i}].id", f"expected unique CAN ids per bus; id {m.id} on bus "
                              f"{m.bus} is also {seen_id[(m.bus, m.id)]}")
        if m.id == tree.master_id:
            raise ConfigError(file, f"motors[{i}].id", f"expected an id different from master_id {tree.master_id}")
        seen_id[(m.bus, m.id)] = m.joint
    missing = [j for j in JOINT_NAMES if j not in seen_j]
    if missing:
        raise ConfigError(file, "motors", f"expected all {len(JOINT_NAMES)} joints, missing {', '.join(missing)}")
    period = 1.0 / tree.rate_hz
    for key, v, hi_open in (("safety.reply_window_s", tree.safety.reply_window_s, True),
                            ("timing.spin_s", tree.timing.spin_s, False),
                            ("timing.late_tolerance_s", tree.timing.late_tolerance_s, False)):
        if v > period or (hi_open and v == period):
            rb = ")" if hi_open else "]"
            lb = "[" if key == "timing.spin_s" else "("
            raise ConfigError(file, key, f"expected a number in {lb}0, {period:g}{rb} s (the period 1 / rate_hz), "
                              f"got {v:g}")
    check_can_margins(tree, file)


def check_can_margins(cfg, file: str) -> None:
    """Safety margins between sections: the host detects a lost motor before the firmware
    watchdog, one stop round fits the shutdown bound, the damping gain and the velocity limit
    sit inside every motor's kd and V ranges. ``cfg`` is a validated tree or any object with the
    same fields (the CAN backend's CanConfig: its copies made by ``with_changes`` are checked
    again before use)."""
    s = cfg.safety
    period = 1.0 / cfg.rate_hz
    host_detect_s = s.max_missed_replies * period
    if not host_detect_s < s.watchdog_s:
        raise ConfigError(file, "safety.max_missed_replies",
                          f"expected max_missed_replies x period ({host_detect_s * 1e3:.1f} ms) below the firmware "
                          f"watchdog_s ({s.watchdog_s * 1e3:.1f} ms), so the host latches a lost motor first")
    if not s.send_timeout_s * len(cfg.motors) * 2 <= s.shutdown_timeout_s + 1e-12:
        raise ConfigError(file, "safety.shutdown_timeout_s",
                          "expected at least 2 x motors x send_timeout_s, so one full stop round fits")
    for m in cfg.motors:
        g2 = m.gear_ratio ** 2
        if "kd" in m.ranges and not s.damping_kd / g2 <= m.ranges["kd"][1]:
            raise ConfigError(file, "safety.damping_kd", f"expected <= {m.ranges['kd'][1] * g2:g} (kd range of {m.joint})")
        v_hi = min(abs(x) for x in m.ranges["v"]) if "v" in m.ranges else math.inf
        if not s.max_velocity_radps * m.gear_ratio < v_hi:
            raise ConfigError(file, "safety.max_velocity_radps",
                              f"expected below the V range of {m.joint} ({v_hi / m.gear_ratio:g} rad/s at the joint): "
                              "a reading at a range end is saturated")


def check_can_robot(cfg, robot, file: str) -> None:
    """Cross-checks against the robot config: the loop rate, each motor's torque limit below the
    robot's, each joint's limits (+- the position fault margin) mapping inside the motor's P
    range (``p_motor = gear_ratio * direction * (q_joint - zero_offset_rad)``). ``motors[i]`` in
    the errors is the i-th motor of ``cfg`` (file order for a tree, joint order for a CanConfig,
    the same for configs/can.yaml)."""
    rate = float(robot.outer_loop.rate_hz)
    if abs(rate - cfg.rate_hz) > 1e-9:
        raise ConfigError(file, "rate_hz", f"expected the robot's outer-loop rate {rate:g} Hz, got {cfg.rate_hz:g}")
    tmax = float(robot.motor.max_torque_Nm)
    qmin, qmax = robot.leg.q_min_rad, robot.leg.q_max_rad
    for i, m in enumerate(cfg.motors):
        key = f"motors[{i}]"
        if m.torque_limit_Nm > tmax + 1e-12:
            raise ConfigError(file, f"{key}.torque_limit_Nm",
                              f"expected <= robot motor.max_torque_Nm {tmax:g} Nm, got {m.torque_limit_Nm:g}")
        jt = JOINT_NAMES.index(m.joint) % 3
        lo, hi = sorted(m.gear_ratio * m.direction * (float(q) - m.zero_offset_rad) for q in (qmin[jt], qmax[jt]))
        margin = abs(cfg.safety.position_fault_margin_rad * m.gear_ratio)
        p_lo, p_hi = m.ranges.get("p", (-math.inf, math.inf))
        if lo - margin <= p_lo or hi + margin >= p_hi:
            raise ConfigError(file, f"{key}.ranges.p",
                              f"expected the joint limits (+- fault margin) of {m.joint} to map inside "
                              f"the motor's P range {p_lo:g}..{p_hi:g} rad, they map to "
                              f"{lo - margin:.3f}..{hi + margin:.3f}")


def load_can(path: str | Path, robot=None):
    """Read and validate a CAN map in the config layer (structure and every check of this
    module; with ``robot``, also :func:`check_can_robot`). Returns the validated tree. The CAN
    backend's loader adds the protocols' own checks and builds its dataclasses."""
    from .schema import read_yaml

    tree = validate_can(read_yaml(path), str(path))
    if robot is not None:
        check_can_robot(tree, robot, str(path))
    return tree
