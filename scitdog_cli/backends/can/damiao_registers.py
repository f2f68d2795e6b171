"""Damiao DM registers over CAN: the frames that read, write and save them, and the checks
preflight runs on what a motor reports (control mode, command watchdog, scaling, ids).

The register protocol (Damiao's host tool and DM_Control_Python ``DM_CAN.py``, read for the
facts): every request goes to CAN id ``0x7FF``, 8 bytes::

    read   [ESC_ID low, ESC_ID high, 0x33, RID, 0, 0, 0, 0]
    write  [ESC_ID low, ESC_ID high, 0x55, RID, value (4 bytes, little-endian)]
    save   [ESC_ID low, ESC_ID high, 0xAA, 0x01, 0, 0, 0, 0]   (flash; the motor disabled first)

and the motor answers a read or a write on its feedback id (``MST_ID``) with
``[ESC_ID low, ESC_ID high, 0x33 or 0x55, RID, value]``. Values are ``uint32`` for the RIDs
7..10, 13..16 and 35..36 and IEEE-754 ``float32`` otherwise, both little-endian.

The registers checked at preflight (:func:`check_registers`):

=========  ===  =====================================================================
MST_ID       7  feedback id: must be can.yaml's ``master_id``
ESC_ID       8  command id: must be the motor's ``id``
TIMEOUT      9  command watchdog in 50 us units, 0 = off (Seeed's DM wiki: "CAN Timeout")
CTRL_MODE   10  1 MIT, 2 position-velocity, 3 velocity, 4 torque-position: must be 1
PMAX        21  the MIT position range +-PMAX: must be ``ranges.p``
VMAX        22  +-VMAX: must be ``ranges.v``
TMAX        23  +-TMAX: must be ``ranges.t``
=========  ===  =====================================================================
"""
from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import NamedTuple

from .protocol import Frame

__all__ = ["REGISTER_ID", "RID", "MST_ID", "ESC_ID", "TIMEOUT", "CTRL_MODE", "PMAX", "VMAX", "TMAX",
           "CHECKED", "CONTROL_MODES", "TIMEOUT_UNIT_S", "is_uint_register", "read_frame", "write_frame",
           "save_frame", "register_reply", "RegisterReply", "decode_register_reply", "check_registers",
           "cansend"]

REGISTER_ID = 0x7FF
OP_READ, OP_WRITE, OP_SAVE = 0x33, 0x55, 0xAA
MST_ID, ESC_ID, TIMEOUT, CTRL_MODE = 7, 8, 9, 10
PMAX, VMAX, TMAX = 21, 22, 23
RID = {"MST_ID": MST_ID, "ESC_ID": ESC_ID, "TIMEOUT": TIMEOUT, "CTRL_MODE": CTRL_MODE,
       "PMAX": PMAX, "VMAX": VMAX, "TMAX": TMAX}
#: the registers preflight reads, in this order
CHECKED = (CTRL_MODE, TIMEOUT, MST_ID, ESC_ID, PMAX, VMAX, TMAX)
CONTROL_MODES = {1: "MIT", 2: "position-velocity", 3: "velocity", 4: "torque-position"}
TIMEOUT_UNIT_S = 50e-6
_NAMES = {v: k for k, v in RID.items()}


def is_uint_register(rid: int) -> bool:
    """``uint32`` registers (RIDs 7..10, 13..16, 35..36); the others are ``float32``."""
    return 7 <= rid <= 10 or 13 <= rid <= 16 or 35 <= rid <= 36


def _value_bytes(rid: int, value: float | int) -> bytes:
    return struct.pack("<I", int(value)) if is_uint_register(rid) else struct.pack("<f", float(value))


def read_frame(esc_id: int, rid: int) -> Frame:
    return Frame(REGISTER_ID, bytes((esc_id & 0xFF, (esc_id >> 8) & 0xFF, OP_READ, rid, 0, 0, 0, 0)))


def write_frame(esc_id: int, rid: int, value: float | int) -> Frame:
    return Frame(REGISTER_ID, bytes((esc_id & 0xFF, (esc_id >> 8) & 0xFF, OP_WRITE, rid)) + _value_bytes(rid, value))


def save_frame(esc_id: int) -> Frame:
    return Frame(REGISTER_ID, bytes((esc_id & 0xFF, (esc_id >> 8) & 0xFF, OP_SAVE, 0x01, 0, 0, 0, 0)))


def register_reply(esc_id: int, rid: int, value: float | int, op: int = OP_READ) -> bytes:
    """The motor's answer to a read (or write) of ``rid`` (the firmware side; simulated boards)."""
    return bytes((esc_id & 0xFF, (esc_id >> 8) & 0xFF, op, rid)) + _value_bytes(rid, value)


class RegisterReply(NamedTuple):
    esc_id: int
    op: int
    rid: int
    value: float


def decode_register_reply(data: bytes | bytearray) -> RegisterReply | None:
    """A register answer (8 bytes, op 0x33 or 0x55), else None."""
    if len(data) != 8 or data[2] not in (OP_READ, OP_WRITE):
        return None
    rid = data[3]
    raw = bytes(data[4:8])
    value = float(struct.unpack("<I", raw)[0]) if is_uint_register(rid) else float(struct.unpack("<f", raw)[0])
    return RegisterReply(data[0] | (data[1] << 8), data[2], rid, value)


def cansend(channel: str, frame: Frame) -> str:
    """The can-utils command that sends ``frame`` (``cansend can0 7FF#0100550A01000000``)."""
    return f"cansend {channel} {frame.arbitration_id:03X}#{frame.data.hex().upper()}"


def _same_float(a: float, b: float) -> bool:
    # a float32 register against a YAML number: equal to float32 precision
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def check_registers(motor, regs: Mapping[int, float], master_id: int, channel: str,
                    watchdog_limit_s: float) -> tuple[list[str], list[str], float | None]:
    """What ``regs`` (RID -> value, as read) says about ``motor`` (a MotorConfig).

    Returns ``(problems, watchdog_problems, watchdog_s)``: the register mismatches (each with the
    ``cansend`` commands that fix it: write, then save to flash with the motor disabled), the
    watchdog's (off, or longer than ``watchdog_limit_s``; separate because an explicit flag may
    accept them), and the watchdog in seconds (None if TIMEOUT was not read; 0 = off)."""
    esc = int(motor.can_id)
    problems: list[str] = []

    def fix(rid: int, value: float | int) -> str:
        return f"{cansend(channel, write_frame(esc, rid, value))} && {cansend(channel, save_frame(esc))}"

    missing = [_NAMES[r] for r in CHECKED if r not in regs]
    if missing:
        problems.append(f"registers {', '.join(missing)} not answered (firmware too old for register reads?)")
    mode = regs.get(CTRL_MODE)
    if mode is not None and int(mode) != 1:
        problems.append(f"control mode {int(mode)} ({CONTROL_MODES.get(int(mode), 'unknown')}), not MIT (1); "
                        f"fix: {fix(CTRL_MODE, 1)}")
    mst = regs.get(MST_ID)
    if mst is not None and int(mst) != master_id:
        problems.append(f"MST_ID 0x{int(mst):03X} (feedback id), can.yaml master_id is 0x{master_id:03X}; "
                        f"fix: {fix(MST_ID, master_id)}")
    escr = regs.get(ESC_ID)
    if escr is not None and int(escr) != esc:
        problems.append(f"ESC_ID 0x{int(escr):03X}, can.yaml id is 0x{esc:03X}")
    for rid, key in ((PMAX, "p"), (VMAX, "v"), (TMAX, "t")):
        val = regs.get(rid)
        if val is None or key not in motor.ranges:
            continue
        lo, hi = motor.ranges[key]
        if not (_same_float(val, hi) and _same_float(-val, lo)):
            problems.append(f"{_NAMES[rid]} {val:g}, can.yaml ranges.{key} is [{lo:g}, {hi:g}] (every "
                            f"{'position' if key == 'p' else 'velocity' if key == 'v' else 'torque'} would be "
                            f"rescaled); fix can.yaml, or: {fix(rid, hi)}")
    wd = regs.get(TIMEOUT)
    wd_problems: list[str] = []
    wd_s = None
    if wd is not None:
        wd_s = int(wd) * TIMEOUT_UNIT_S
        target = max(1, int(watchdog_limit_s / TIMEOUT_UNIT_S))
        if int(wd) == 0:
            wd_problems.append(f"command watchdog off (TIMEOUT 0); fix: {fix(TIMEOUT, target)}")
        elif wd_s > watchdog_limit_s + 1e-12:
            wd_problems.append(f"command watchdog {wd_s * 1e3:g} ms (TIMEOUT {int(wd)} x 50 us) longer than "
                               f"safety.watchdog_s {watchdog_limit_s * 1e3:g} ms; fix: {fix(TIMEOUT, target)}")
    return problems, wd_problems, wd_s
