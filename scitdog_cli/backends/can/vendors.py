"""Vendor plugins of the MIT protocol family: CubeMars AK (MIT mode) and Damiao DM (MIT mode).

Both take the MIT command frame unchanged (8 bytes to CAN id = motor id, ``p(16) | v(12) |
kp(12) | kd(12) | t_ff(12)``, the firmware's truncating scaling, see :mod:`.mit`) and the
special frames ``FF..FC`` (enable), ``FF..FD`` (disable), ``FF..FE`` (set zero). They differ
in the reply, which both send to the master id with 8 data bytes:

**CubeMars AK series, MIT mode** (CubeMars "AK Series Actuator Driver Manual" V1.0.8, 5.3
"MIT power mode driver board sending data definition"; TMotorCANControl ``mit_can.py``)::

    identifier: "0X00 + Drive ID" in the manual (the motor's own id); other firmware answers on
                the master id. ``reply_id`` per motor model: master, motor or auto (preflight
                detects it per motor; the receive filters pass both)
    length:     the manual writes "DLC: 6 bytes" above 8 data fields; 6- and 8-byte replies
                are both decoded (6 bytes: no temperature, no error code)
    byte0 driver (motor) id
    byte1-2 position p(16);  byte3 v[11:4];  byte4 v[3:0] | i[11:8];  byte5 i[7:0]
    byte6 motor temperature, uint8 = temperature_C + temperature_offset_C (the firmware's: 0 in
          the manual and TMotorCANControl, which read it as is; firmware adding 40 exists)
    byte7 error code, MIT mode (TMotorCANControl ERROR_CODES): 0 none, 1 over-temperature,
          2 over-current, 3 over-voltage, 4 under-voltage, 5 encoder fault, 6 phase current
          unbalance (not "MOSFET over-temperature", which is 6 of the servo-mode list)

**Damiao DM (e.g. DM-J4310-2EC), MIT mode** (DM-J4310-2EC user manual, "feedback frame")::

    byte0 ID[3:0] | ERR[3:0] << 4   (low nibble: the motor's CAN id, low 4 bits;
                                    high nibble: state 0 disabled, 1 enabled, 8 over-voltage,
                                    9 under-voltage, 0xA over-current, 0xB MOS over-temperature,
                                    0xC rotor over-temperature, 0xD communication lost, 0xE overload)
    byte1-2 POS p(16);  byte3 VEL[11:4];  byte4 VEL[3:0] | T[11:8];  byte5 T[7:0]
    byte6 T_MOS   driver MOSFET temperature, degC (uint8, no offset)
    byte7 T_Rotor motor coil temperature, degC (uint8, no offset)

Because byte 0 carries only four bits of the id, Damiao replies are routed by ``id & 0xF``:
two Damiao motors on one bus must differ in their id's low nibble (the loader checks it), and
the motor's MST_ID (feedback id, set with Damiao's tool) must equal ``master_id``. A Damiao
reply's state "enabled" is not an error; every state >= 8 is (``error`` = the state code).
``FF..FB`` clears a latched Damiao error (:meth:`DamiaoProtocol.clear_error`).

``pack_*_reply`` are the firmware side (used by the simulated boards and the tests).
"""
from __future__ import annotations

from typing import ClassVar

from . import mit
from .models import CUBEMARS_MIT_ERRORS
from .protocol import Frame, MitProtocol, MotorReply, register_protocol

__all__ = ["CubeMarsProtocol", "DamiaoProtocol", "pack_cubemars_reply", "pack_damiao_reply",
           "CUBEMARS_ERRORS", "DAMIAO_STATES", "DAMIAO_CLEAR_ERROR"]

CUBEMARS_ERRORS = CUBEMARS_MIT_ERRORS
DAMIAO_STATES = {0: "disabled", 1: "enabled", 8: "over-voltage", 9: "under-voltage", 0xA: "over-current",
                 0xB: "MOS over-temperature", 0xC: "rotor over-temperature", 0xD: "communication lost",
                 0xE: "overload"}
DAMIAO_CLEAR_ERROR = bytes([0xFF] * 7 + [0xFB])


def _pvi(p: float, v: float, i_or_t: float, r: mit.MitRanges, i_range=None) -> tuple[int, int, int]:
    lo, hi = i_range if i_range is not None else (r.t_min, r.t_max)
    return (mit.float_to_uint(p, r.p_min, r.p_max, mit.P_BITS), mit.float_to_uint(v, r.v_min, r.v_max, mit.V_BITS),
            mit.float_to_uint(i_or_t, lo, hi, mit.T_BITS))


def pack_cubemars_reply(motor_id: int, p: float, v: float, i_or_t: float, ranges: mit.MitRanges,
                        temperature_C: float, error: int = 0, *, i_range=None, temperature_offset_C: float = 0.0,
                        dlc: int = 8) -> bytes:
    """CubeMars AK MIT-mode reply (8 bytes, or the first 6 with ``dlc=6``; module docstring)."""
    if not 0 <= motor_id <= 0xFF:
        raise ValueError(f"CubeMars motor id must fit one byte, got {motor_id}")
    if dlc not in (6, 8):
        raise ValueError(f"CubeMars replies are 6 or 8 bytes, got {dlc}")
    p_u, v_u, i_u = _pvi(p, v, i_or_t, ranges, i_range)
    temp = min(255, max(0, int(temperature_C + temperature_offset_C)))
    out = bytes((motor_id, p_u >> 8, p_u & 0xFF, v_u >> 4, ((v_u & 0xF) << 4) | (i_u >> 8), i_u & 0xFF,
                 temp, int(error) & 0xFF))
    return out[:dlc]


def pack_damiao_reply(motor_id: int, state: int, p: float, v: float, t: float, ranges: mit.MitRanges,
                      t_mos_C: float, t_rotor_C: float) -> bytes:
    """Damiao MIT-mode feedback frame (8 bytes, module docstring)."""
    if not 0 <= state <= 0xF:
        raise ValueError(f"Damiao state must fit a nibble, got {state}")
    p_u, v_u, t_u = _pvi(p, v, t, ranges)
    clamp = lambda x: min(255, max(0, int(x)))  # noqa: E731
    return bytes(((state << 4) | (motor_id & 0xF), p_u >> 8, p_u & 0xFF, v_u >> 4,
                  ((v_u & 0xF) << 4) | (t_u >> 8), t_u & 0xFF, clamp(t_mos_C), clamp(t_rotor_C)))


@register_protocol("cubemars")
class CubeMarsProtocol(MitProtocol):
    """CubeMars AK series in MIT mode: MIT commands; 6- or 8-byte replies (temperature with
    the firmware's offset, error code) on the master id or on the motor's own id (module
    docstring). ``reply_key`` accepts both forms; the backend records, per motor, which one
    arrived (preflight's auto-detection) and refuses one the model rules out."""

    REPLY_LENGTHS = (6, 8)

    def __init__(self, motor, master_id: int):
        super().__init__(motor, master_id)
        mo = motor.model
        self.temperature_offset_C = float(mo.temperature_offset_C) if mo is not None else 0.0
        self.reply_id = mo.reply_id if mo is not None else "master"

    @classmethod
    def reply_dlc(cls, motor) -> int:
        return 8

    @classmethod
    def reply_filters(cls, motor, master_id: int) -> list[dict]:
        # the master id, and the motor's own id ("0X00 + Drive ID") unless the model rules it out
        out = [{"can_id": int(master_id), "can_mask": 0x7FF, "extended": False}]
        if motor.model is None or motor.model.reply_id != "master":
            out.append({"can_id": int(motor.can_id), "can_mask": 0x7FF, "extended": False})
        return out

    @classmethod
    def reply_key(cls, arbitration_id, data, master_id):
        if len(data) in cls.REPLY_LENGTHS and (arbitration_id == master_id or arbitration_id == data[0]):
            return data[0]
        return None

    @staticmethod
    def reply_form(arbitration_id: int, master_id: int) -> str:
        """``master`` or ``motor``: which id a reply came on."""
        return "master" if arbitration_id == master_id else "motor"

    def decode_reply(self, data) -> MotorReply:
        n = len(data)
        if n not in self.REPLY_LENGTHS:
            raise ValueError(f"CubeMars AK reply must be 6 or 8 bytes, got {n}")
        r = super().decode_reply(data[:6])
        if n == 6:
            return r
        t = float(data[6]) - self.temperature_offset_C
        return MotorReply(r.key, r.position, r.velocity, r.effort, t, int(data[7]), None, (t,))

    def describe_error(self, code: int) -> str:
        return f"motor error code {code} ({CUBEMARS_ERRORS.get(code, 'unknown')})"


@register_protocol("damiao")
class DamiaoProtocol(MitProtocol):
    """Damiao DM motors in MIT mode: MIT commands; replies carry id and state nibbles and two
    temperatures (module docstring)."""

    REPLY_LENGTHS = (8,)
    OPTIONAL_RANGES: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def reply_dlc(cls, motor) -> int:
        return 8

    @classmethod
    def validate(cls, motor) -> list[tuple[str, str]]:
        out = super().validate(motor)
        if motor.reply_effort != "torque":
            out.append(("reply_effort", "expected torque (Damiao replies carry the torque, T range)"))
        return out

    @classmethod
    def key_of(cls, motor) -> int:
        return int(motor.can_id) & 0xF

    @classmethod
    def reply_key(cls, arbitration_id, data, master_id):
        if arbitration_id == master_id and len(data) == 8:
            return data[0] & 0xF
        return None

    @property
    def key(self) -> int:
        return self.can_id & 0xF

    def clear_error(self) -> Frame:
        """``FF..FB``: clear the motor's latched error state."""
        return Frame(self.can_id, DAMIAO_CLEAR_ERROR)

    def decode_reply(self, data) -> MotorReply:
        if len(data) != 8:
            raise ValueError(f"Damiao reply must be 8 bytes, got {len(data)}")
        d = data
        p0, ps = self.pos_map
        v0, vs = self.vel_map
        e0, es = self.torque_map
        state = d[0] >> 4
        t_mos, t_rotor = float(d[6]), float(d[7])
        return MotorReply(d[0] & 0xF, ((d[1] << 8) | d[2]) * ps + p0, ((d[3] << 4) | (d[4] >> 4)) * vs + v0,
                          (((d[4] & 0xF) << 8) | d[5]) * es + e0, max(t_mos, t_rotor),
                          0 if state <= 1 else state, None, (t_mos, t_rotor), None, state)

    def describe_error(self, code: int) -> str:
        return f"motor state {code:#x} ({DAMIAO_STATES.get(code, 'unknown')})"

    def classify(self, data) -> str:
        if bytes(data) == DAMIAO_CLEAR_ERROR:
            return "clear_error"
        return super().classify(data)
