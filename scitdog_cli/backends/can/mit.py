"""MIT mini-cheetah motor protocol: a pure codec (bytes in, numbers out; no I/O).

Used by bgkatz ``motorcontrol`` (Mini Cheetah), T-Motor/CubeMars AK in MIT mode, Damiao DM and
many DIY legs (the vendors' own reply layouts are in :mod:`.vendors`). Units are the motor's: position [rad] and velocity [rad/s] of the output shaft,
torque [Nm], gains [Nm/rad], [Nm s/rad]. Joint-space mapping (direction, zero offset, gear
ratio) is the backend's job, not the codec's.

Scaling (as the firmware does it, in :func:`float_to_uint`)::

    u = int((x - lo) * (2**bits - 1) / (hi - lo))      after clamping x to [lo, hi]; TRUNCATES
    x = u * (hi - lo) / (2**bits - 1) + lo

Truncation, not rounding: 0 Nm is not representable on a symmetric range. At T = +-18 Nm,
``u(0) = int(18 * 4095 / 36) = int(2047.5) = 2047`` which decodes to ``-0.0044 Nm``. (Host
libraries that scale by ``2**bits / span`` are one LSB off; this module is not.) The
arithmetic is Python double precision; the firmware uses float32, which can differ only when
``(x - lo) * (2**bits - 1) / span`` lands within float32 epsilon of an integer.

Command frame, 8 bytes to CAN ID = motor ID, big-endian bit packing
``p(16) | v(12) | kp(12) | kd(12) | t_ff(12)``::

    byte0-1 p;  byte2 v[11:4];  byte3 v[3:0]|kp[11:8];  byte4 kp[7:0];
    byte5 kd[11:4];  byte6 kd[3:0]|t[11:8];  byte7 t[7:0]

Reply, to the master ID (default 0), for every frame the motor receives::

    byte0 motor ID; byte1-2 p(16); byte3 v[11:4]; byte4 v[3:0]|i[11:8]; byte5 i[7:0]
    7 bytes (bgkatz motorcontrol): byte6 8 bits over [VB_MIN, VB_MAX] (0..40 V): the bus voltage
        in the interrupt variant, the voltage headroom v_max - v_ref in the polled one (the
        current firmware; its torque field is then the largest i_q since the last command:
        :mod:`.models`)
    8 bytes: byte6 temperature + an offset, byte7 error code (this codec: + 40; the CubeMars
        plugin uses its firmware's offset, 0 per the AK manual V1.0.8 and TMotorCANControl)
    (Damiao DM replies are NOT this layout: their byte 0 holds id and state nibbles and bytes
    6-7 two temperatures without offset; see :mod:`.vendors`)

The third reply field is the measured torque (bgkatz: ``i_q * KT``) on most firmware, scaled
with the T range; some firmware sends the phase current in A with its own range (``i_range``).
The 8-byte temperature byte is ``temperature_C + TEMPERATURE_OFFSET_C`` here (-40..215 degC);
the ``cubemars`` plugin takes the offset from the motor's model (``temperature_offset_C``).

Special frames (8 bytes): ``FF FF FF FF FF FF FF FC`` enter motor mode, ``...FD`` exit,
``...FE`` set the current position as zero.

**Special-frame collision.** A command with every field at its maximum packs to all ones, and
with t near its maximum it *is* ``FF..FC``/``FD``/``FE``: a saturated torque command would
put the motor in or out of motor mode or re-zero its encoder. :func:`pack_command` therefore
clamps every field's integer code to ``2**bits - 1 - SATURATION_MARGIN_LSB`` (``0xFFFD`` for
p, ``0xFFD`` for the 12-bit fields). One LSB would already make byte1 of p differ from 0xFF;
the second LSB is margin so that even a host or firmware scaling one LSB differently (the
``2**bits / span`` variant above) cannot reach the all-ones pattern. The cost is 2 LSB of range
at the top of each field (0.035 Nm at T = +-36 Nm). A fully saturated command is
``FF FD FF DF FD FF DF FD``.

Torque mode as in the paper: ``kp = kd = 0`` and the torque as ``t_ff``; the motor's own
current loop is the paper's 5 kHz inner PI. Joint PD mode: send ``p, v, kp, kd`` as well.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

__all__ = [
    "MitRanges", "MitCommand", "MitReply", "float_to_uint", "uint_to_float",
    "pack_command", "unpack_command", "unpack_command_raw", "pack_reply", "unpack_reply",
    "quantize_command", "is_special", "special_name",
    "ENTER_MOTOR_MODE", "EXIT_MOTOR_MODE", "SET_ZERO", "SPECIAL_FRAMES",
    "P_BITS", "V_BITS", "KP_BITS", "KD_BITS", "T_BITS", "SATURATION_MARGIN_LSB",
    "TEMPERATURE_OFFSET_C", "VB_RANGE_V",
]

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", SET_ZERO: "zero"}

P_BITS = 16
V_BITS = KP_BITS = KD_BITS = T_BITS = 12
SATURATION_MARGIN_LSB = 2
TEMPERATURE_OFFSET_C = 40
VB_RANGE_V = (0.0, 40.0)        # bgkatz motorcontrol VB_MIN, VB_MAX (7-byte replies)

_P_CMD_MAX = (1 << P_BITS) - 1 - SATURATION_MARGIN_LSB      # 0xFFFD
_12_CMD_MAX = (1 << 12) - 1 - SATURATION_MARGIN_LSB         # 0xFFD


@dataclass(frozen=True)
class MitRanges:
    """Scaling ranges of one motor's firmware (they cannot be read back over CAN)."""

    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_min: float
    kp_max: float
    kd_min: float
    kd_max: float
    t_min: float
    t_max: float

    def __post_init__(self):
        for f in self.__dataclass_fields__:
            v = float(getattr(self, f))
            if not math.isfinite(v):
                raise ValueError(f"MitRanges.{f} must be finite, got {v!r}")
            object.__setattr__(self, f, v)
        for k in ("p", "v", "kp", "kd", "t"):
            if not getattr(self, k + "_min") < getattr(self, k + "_max"):
                raise ValueError(f"MitRanges: {k}_min must be < {k}_max")

    @classmethod
    def from_mapping(cls, m: Mapping[str, Sequence[float]]) -> MitRanges:
        """From ``{'p': [lo, hi], 'v': [...], 'kp': [...], 'kd': [...], 't': [...]}``."""
        kw = {}
        for k in ("p", "v", "kp", "kd", "t"):
            lo, hi = m[k]
            kw[k + "_min"], kw[k + "_max"] = lo, hi
        return cls(**kw)

    def lsb(self, field: str) -> float:
        """One code step of ``field`` (``'p'``, ``'v'``, ``'kp'``, ``'kd'``, ``'t'``)."""
        bits = P_BITS if field == "p" else 12
        return (getattr(self, field + "_max") - getattr(self, field + "_min")) / ((1 << bits) - 1)

    def command_max(self, field: str) -> float:
        """The largest value a command can carry for ``field`` (max minus the 2-LSB margin)."""
        bits = P_BITS if field == "p" else 12
        lo = getattr(self, field + "_min")
        return uint_to_float((1 << bits) - 1 - SATURATION_MARGIN_LSB, lo,
                             getattr(self, field + "_max"), bits)


class MitCommand(NamedTuple):
    p: float
    v: float
    kp: float
    kd: float
    t_ff: float


class MitReply(NamedTuple):
    motor_id: int
    p: float
    v: float
    t: float                      # torque [Nm] (or current [A] when decoded with i_range)
    temperature_C: float | None
    error: int | None
    bus_voltage_V: float | None = None   # 7-byte replies


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Firmware encoding: clamp ``x`` to [lo, hi], then ``int((x-lo)*(2^bits-1)/(hi-lo))``."""
    if x != x:
        raise ValueError("cannot encode NaN")
    if x < lo:
        x = lo
    elif x > hi:
        x = hi
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """Firmware decoding: ``u * (hi - lo) / (2^bits - 1) + lo``."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def _codes(p: float, v: float, kp: float, kd: float, t_ff: float, r: MitRanges):
    for name, x in (("p", p), ("v", v), ("kp", kp), ("kd", kd), ("t_ff", t_ff)):
        if not math.isfinite(x):
            raise ValueError(f"pack_command: {name} is not finite ({x!r})")
    p_u = min(float_to_uint(p, r.p_min, r.p_max, P_BITS), _P_CMD_MAX)
    v_u = min(float_to_uint(v, r.v_min, r.v_max, V_BITS), _12_CMD_MAX)
    kp_u = min(float_to_uint(kp, r.kp_min, r.kp_max, KP_BITS), _12_CMD_MAX)
    kd_u = min(float_to_uint(kd, r.kd_min, r.kd_max, KD_BITS), _12_CMD_MAX)
    t_u = min(float_to_uint(t_ff, r.t_min, r.t_max, T_BITS), _12_CMD_MAX)
    return p_u, v_u, kp_u, kd_u, t_u


def pack_command(p: float, v: float, kp: float, kd: float, t_ff: float,
                 ranges: MitRanges) -> bytes:
    """8-byte command; every field clamped to its range and to max - 2 LSB (module doc).

    Raises ``ValueError`` on a non-finite input (never send NaN to a motor).
    """
    p_u, v_u, kp_u, kd_u, t_u = _codes(p, v, kp, kd, t_ff, ranges)
    return bytes((
        p_u >> 8, p_u & 0xFF,
        v_u >> 4, ((v_u & 0xF) << 4) | (kp_u >> 8), kp_u & 0xFF,
        kd_u >> 4, ((kd_u & 0xF) << 4) | (t_u >> 8), t_u & 0xFF,
    ))


def quantize_command(p: float, v: float, kp: float, kd: float, t_ff: float,
                     ranges: MitRanges) -> MitCommand:
    """What the motor will decode from :func:`pack_command` of these values."""
    r = ranges
    p_u, v_u, kp_u, kd_u, t_u = _codes(p, v, kp, kd, t_ff, r)
    return MitCommand(uint_to_float(p_u, r.p_min, r.p_max, P_BITS),
                      uint_to_float(v_u, r.v_min, r.v_max, V_BITS),
                      uint_to_float(kp_u, r.kp_min, r.kp_max, KP_BITS),
                      uint_to_float(kd_u, r.kd_min, r.kd_max, KD_BITS),
                      uint_to_float(t_u, r.t_min, r.t_max, T_BITS))


def unpack_command_raw(data: bytes) -> tuple[int, int, int, int, int]:
    """Integer codes ``(p, v, kp, kd, t)`` of an 8-byte command."""
    if len(data) != 8:
        raise ValueError(f"MIT command must be 8 bytes, got {len(data)}")
    d = data
    p_u = (d[0] << 8) | d[1]
    v_u = (d[2] << 4) | (d[3] >> 4)
    kp_u = ((d[3] & 0xF) << 8) | d[4]
    kd_u = (d[5] << 4) | (d[6] >> 4)
    t_u = ((d[6] & 0xF) << 8) | d[7]
    return p_u, v_u, kp_u, kd_u, t_u


def unpack_command(data: bytes, ranges: MitRanges) -> MitCommand:
    """Decode a command as the motor firmware does (for the simulated node and log decoding)."""
    r = ranges
    p_u, v_u, kp_u, kd_u, t_u = unpack_command_raw(data)
    return MitCommand(uint_to_float(p_u, r.p_min, r.p_max, P_BITS),
                      uint_to_float(v_u, r.v_min, r.v_max, V_BITS),
                      uint_to_float(kp_u, r.kp_min, r.kp_max, KP_BITS),
                      uint_to_float(kd_u, r.kd_min, r.kd_max, KD_BITS),
                      uint_to_float(t_u, r.t_min, r.t_max, T_BITS))


def is_special(data: bytes) -> bool:
    return bytes(data) in SPECIAL_FRAMES


def special_name(data: bytes) -> str | None:
    """``'enter'``, ``'exit'``, ``'zero'`` for a special frame, else ``None``."""
    return SPECIAL_FRAMES.get(bytes(data))


def pack_reply(motor_id: int, p: float, v: float, i_or_t: float, ranges: MitRanges,
               temperature: float | None = None, error: int | None = None, *,
               i_range: tuple[float, float] | None = None, bus_voltage: float | None = None,
               vb_range: tuple[float, float] = VB_RANGE_V) -> bytes:
    """Motor reply: 6 bytes, 7 with ``bus_voltage`` (bgkatz), or 8 when ``temperature`` or
    ``error`` is given (CubeMars AK).

    Values are clamped to the ranges (real firmware may wrap instead; the host treats a reading
    at a range end as out of range either way). ``i_range`` scales the third field as a current
    instead of the T range.
    """
    if not 0 <= motor_id <= 0xFF:
        raise ValueError(f"MIT motor id must fit one byte, got {motor_id}")
    r = ranges
    lo, hi = i_range if i_range is not None else (r.t_min, r.t_max)
    p_u = float_to_uint(p, r.p_min, r.p_max, P_BITS)
    v_u = float_to_uint(v, r.v_min, r.v_max, V_BITS)
    i_u = float_to_uint(i_or_t, lo, hi, T_BITS)
    out = bytes((motor_id, p_u >> 8, p_u & 0xFF, v_u >> 4, ((v_u & 0xF) << 4) | (i_u >> 8),
                 i_u & 0xFF))
    if bus_voltage is not None:
        if temperature is not None or error is not None:
            raise ValueError("a reply carries either the bus voltage (7 bytes) or temperature/error (8 bytes)")
        return out + bytes((float_to_uint(bus_voltage, vb_range[0], vb_range[1], 8),))
    if temperature is None and error is None:
        return out
    temp_b = 0 if temperature is None else min(255, max(0, int(temperature) + TEMPERATURE_OFFSET_C))
    err_b = 0 if error is None else int(error) & 0xFF
    return out + bytes((temp_b, err_b))


def unpack_reply(data: bytes, ranges: MitRanges, *,
                 i_range: tuple[float, float] | None = None,
                 vb_range: tuple[float, float] = VB_RANGE_V) -> MitReply:
    """Decode a 6-, 7- or 8-byte reply; ``temperature_C``/``error`` are ``None`` unless 8
    bytes, ``bus_voltage_V`` unless 7."""
    n = len(data)
    if n not in (6, 7, 8):
        raise ValueError(f"MIT reply must be 6, 7 or 8 bytes, got {n}")
    d = data
    r = ranges
    lo, hi = i_range if i_range is not None else (r.t_min, r.t_max)
    p_u = (d[1] << 8) | d[2]
    v_u = (d[3] << 4) | (d[4] >> 4)
    i_u = ((d[4] & 0xF) << 8) | d[5]
    temp = float(d[6] - TEMPERATURE_OFFSET_C) if n == 8 else None
    err = int(d[7]) if n == 8 else None
    vb = uint_to_float(d[6], vb_range[0], vb_range[1], 8) if n == 7 else None
    return MitReply(int(d[0]), uint_to_float(p_u, r.p_min, r.p_max, P_BITS),
                    uint_to_float(v_u, r.v_min, r.v_max, V_BITS),
                    uint_to_float(i_u, lo, hi, T_BITS), temp, err, vb)
