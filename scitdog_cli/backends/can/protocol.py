"""Motor protocol plugins, chosen by name like python-can interfaces.

A :class:`MotorProtocol` instance speaks for ONE motor (its ranges and IDs are per motor) in
the motor's own units; the backend does the joint <-> motor mapping. Built in: ``'mit'`` (here), ``'cubemars'`` and
``'damiao'`` (:mod:`.vendors`).
Others (``'odrive'``, ``'moteus'``, ``'cybergear'``...) register with :func:`register_protocol`
or through the ``scitdog.can_protocols`` entry-point group (``name = "pkg.module:Class"``).

Reply routing: every protocol class says, for a received frame, which motor key it belongs to
(:meth:`MotorProtocol.reply_key`; MIT replies all share the master ID and carry the motor ID in
byte 0). The backend builds one ``key -> motor`` table per bus from :attr:`MotorProtocol.key`.
"""
from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from typing import ClassVar, NamedTuple, Protocol

from ...registry import PluginTable
from . import mit
from .models import FirmwareModel


class MotorConfig(Protocol):
    """What a protocol reads of a motor's configuration (:class:`scitdog_cli.backends.can.config.
    MotorConfig` has it; named here so that the protocols need not import the CAN map, which
    looks them up by name)."""

    @property
    def can_id(self) -> int: ...
    @property
    def gear_ratio(self) -> float: ...
    @property
    def torque_limit_Nm(self) -> float: ...
    @property
    def ranges(self) -> Mapping[str, tuple[float, float]]: ...
    @property
    def reply_effort(self) -> str: ...
    @property
    def reply_dlc(self) -> int | None: ...
    @property
    def model(self) -> FirmwareModel | None: ...

__all__ = ["Frame", "MotorReply", "MotorProtocol", "MitProtocol", "register_protocol",
           "get_protocol", "protocol_names", "PROTOCOLS", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "scitdog.can_protocols"


class Frame(NamedTuple):
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False


class MotorReply(NamedTuple):
    """A decoded reply in motor units. ``effort`` is torque [Nm] or current [A] per config.

    ``temperature_C`` is the hottest temperature the reply reports (Damiao: max of MOSFET and
    rotor); ``error`` is 0 when the motor reports no fault (None when the layout has no error
    field); ``bus_voltage_V`` (7-byte bgkatz replies, interrupt variant), ``voltage_headroom_V``
    (7-byte bgkatz replies, polled variant: ``v_max - v_ref``) and ``temperatures_C`` (every
    reported temperature, e.g. ``(mos, rotor)``) are None when absent. What ``effort`` means
    is the protocol instance's :attr:`MotorProtocol.effort_meaning`.
    """

    key: int
    position: float
    velocity: float
    effort: float
    temperature_C: float | None
    error: int | None
    bus_voltage_V: float | None = None
    temperatures_C: tuple[float, ...] | None = None
    voltage_headroom_V: float | None = None
    state: int | None = None                 # Damiao: the state nibble (0 disabled, 1 enabled, >= 8 errors)


class MotorProtocol(abc.ABC):
    """One motor's protocol: frames to send, replies to decode (motor units).

    ``effort_meaning``: what a reply's effort holds, ``torque`` (the motor's torque, or its
    current with ``reply_effort: current``) or ``peak_torque`` (bgkatz polled replies: the
    largest ``i_q x KT x GR`` since the previous command).
    """

    name: ClassVar[str] = "abstract"
    effort_meaning: str = "torque"

    def __init__(self, motor: MotorConfig, master_id: int):
        self.motor = motor
        self.master_id = int(master_id)
        self.t_limit: float | None = None      # bring-up torque limit of the packer (motor Nm)

    def set_torque_limit(self, t_motor_Nm: float | None) -> None:
        """Bring-up mode: the packer clamps every command's feed-forward torque to
        ``+-t_motor_Nm`` (motor units) before encoding it, below the firmware's T range
        (None: the T range's own clamp only)."""
        if t_motor_Nm is not None and not t_motor_Nm > 0:
            raise ValueError(f"torque limit must be > 0 Nm, got {t_motor_Nm!r}")
        self.t_limit = None if t_motor_Nm is None else float(t_motor_Nm)

    # ---- configuration ------------------------------------------------------------
    @classmethod
    def validate(cls, motor: MotorConfig) -> list[tuple[str, str]]:
        """Problems with this motor's config as ``(key, expected ...)`` pairs (empty = ok)."""
        return []

    @classmethod
    def reply_dlc(cls, motor: MotorConfig) -> int:
        """Data bytes of this motor's reply frame (the bus budget counts it; default: 8)."""
        return 8

    @classmethod
    def key_of(cls, motor: MotorConfig) -> int:
        """The routing key this motor's replies carry (:meth:`reply_key`); default its CAN id."""
        return int(motor.can_id)

    @classmethod
    def command_dlc(cls, motor: MotorConfig) -> int:
        """Data bytes of the per-cycle command frame (default: 8)."""
        return 8

    @classmethod
    def reply_filters(cls, motor: MotorConfig, master_id: int) -> list[dict]:
        """python-can ``can_filters`` entries that pass this motor's replies (receive filters
        set on the bus; the driver drops everything else). Default: the master id, 11-bit."""
        return [{"can_id": int(master_id), "can_mask": 0x7FF, "extended": False}]

    def describe_error(self, code: int) -> str:
        """Human-readable name of a reply's error code (for fault messages)."""
        return f"motor error code {code}"

    # ---- frames to the motor ---------------------------------------------------------
    @abc.abstractmethod
    def command(self, p: float, v: float, kp: float, kd: float, t_ff: float) -> tuple[Frame, float]:
        """Impedance command; returns the frame and the feed-forward torque the motor will apply
        (after the packer's clamp and quantisation)."""

    @abc.abstractmethod
    def enter(self) -> Frame:
        """Enable the motor (torque on, zero command)."""

    @abc.abstractmethod
    def exit(self) -> Frame:
        """Disable the motor (torque off)."""

    @abc.abstractmethod
    def set_zero(self) -> Frame:
        """Make the current position the encoder zero (calibration only)."""

    def torque(self, t_ff: float) -> tuple[Frame, float]:
        """Torque-mode command (kp = kd = 0, the paper's mode): ``command(0, 0, 0, 0, t_ff)``.
        Protocols may override it with a faster path; the result must be identical."""
        return self.command(0.0, 0.0, 0.0, 0.0, t_ff)

    def zero_torque(self) -> Frame:
        return self.command(0.0, 0.0, 0.0, 0.0, 0.0)[0]

    def damping(self, kd: float) -> Frame:
        """Pure damping: ``tau = -kd * v`` computed by the motor itself."""
        return self.command(0.0, 0.0, 0.0, kd, 0.0)[0]

    def query(self) -> Frame:
        """A torque-off frame that makes the motor reply (preflight; motor mode NOT entered)."""
        return self.zero_torque()

    def scan_frame(self, can_id: int) -> Frame | None:
        """A torque-off query to an arbitrary id on this motor's bus (preflight id scan), or
        None if the protocol cannot probe unknown ids safely."""
        return None

    # ---- frames from the motor ----------------------------------------------------------
    @classmethod
    @abc.abstractmethod
    def reply_key(cls, arbitration_id: int, data: bytes | bytearray, master_id: int) -> int | None:
        """The motor key a received frame belongs to, or None if it is not a reply of this protocol."""

    @property
    @abc.abstractmethod
    def key(self) -> int:
        """The key this motor's replies carry (see :meth:`reply_key`)."""

    @abc.abstractmethod
    def decode_reply(self, data: bytes) -> MotorReply:
        """Decode a reply (raises ValueError if malformed)."""

    def classify(self, data: bytes) -> str:
        """``'enter' | 'exit' | 'zero' | 'command'`` for a frame sent to this motor (log decoding)."""
        return "command"


#: the motor protocols by name; the vendor plugins shipped with scitdog (``cubemars``,
#: ``damiao``) are imported by name on the first lookup (they register on import)
PROTOCOLS = PluginTable("motor protocol", MotorProtocol, package=__package__, builtin=("vendors",),
                        group=ENTRY_POINT_GROUP, refusal="register_protocol expects a MotorProtocol subclass")


def register_protocol(name: str) -> Callable[[type[MotorProtocol]], type[MotorProtocol]]:
    """Class decorator: make a :class:`MotorProtocol` available under ``name``."""
    return PROTOCOLS.register(name)


def protocol_names() -> list[str]:
    return PROTOCOLS.names()


def get_protocol(name: str) -> type[MotorProtocol]:
    """The protocol class registered as ``name`` (KeyError with the available names if unknown)."""
    return PROTOCOLS.get(name)


@register_protocol("mit")
class MitProtocol(MotorProtocol):
    """MIT mini-cheetah protocol (codec in :mod:`.mit`), standard 11-bit IDs.

    Replies of 6 bytes (original bgkatz firmware), 7 bytes (current bgkatz ``motorcontrol``:
    byte 6 is 8 bits over the model's ``vb_range_V`` (or ``ranges.vb``; default 0..40 V as the
    firmware's ``VB_MIN``/``VB_MAX``) and holds, as the model's ``reply_variant`` says, the bus
    voltage (interrupt) or the voltage headroom ``v_max - v_ref`` (polled); polled replies'
    torque field is the largest ``i_q`` since the last command times ``KT x GR``,
    :mod:`.models`) and 8 bytes (temperature + 40, error code: the layout the ``cubemars``
    plugin decodes with its firmware's offset and error names) are all accepted; ``reply_dlc``
    in the motor's config declares which one the firmware sends, for the bus budget (default 8,
    the worst case). A motor without a model: 7-byte replies carry the bus voltage.
    """

    #: 8-bit bus-voltage scaling of 7-byte replies when ``ranges.vb`` is not configured
    DEFAULT_VB_RANGE = mit.VB_RANGE_V
    REPLY_LENGTHS: ClassVar[tuple[int, ...]] = (6, 7, 8)

    def __init__(self, motor: MotorConfig, master_id: int):
        super().__init__(motor, master_id)
        self.ranges = mit.MitRanges.from_mapping(motor.ranges)
        self.i_range = tuple(motor.ranges["i"]) if motor.reply_effort == "current" else None
        self.can_id = int(motor.can_id)
        self._enter = Frame(self.can_id, mit.ENTER_MOTOR_MODE)
        self._exit = Frame(self.can_id, mit.EXIT_MOTOR_MODE)
        self._zero = Frame(self.can_id, mit.SET_ZERO)
        r = self.ranges
        self._t_lo, self._t_hi, self._t_span = r.t_min, r.t_max, r.t_max - r.t_min
        # torque mode: p = v = kp = kd = 0 give constant bytes 0-5 and kd's nibble in byte 6
        self._torque_prefix = mit.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, r)[:6]
        self._t_cmd_max = 4095 - mit.SATURATION_MARGIN_LSB
        self.pos_map = (r.p_min, (r.p_max - r.p_min) / 65535.0)
        self.vel_map = (r.v_min, (r.v_max - r.v_min) / 4095.0)
        lo, hi = self.i_range if self.i_range is not None else (r.t_min, r.t_max)
        self.torque_map = (lo, (hi - lo) / 4095.0)
        mo = motor.model
        vb = motor.ranges.get("vb") or (mo.vb_range_V if mo is not None else None) or self.DEFAULT_VB_RANGE
        vb_lo, vb_hi = tuple(vb)
        self._vb = (vb_lo, (vb_hi - vb_lo) / 255.0)
        self._headroom = mo is not None and mo.byte6_meaning == "voltage_headroom"
        self.effort_meaning = mo.effort_meaning if mo is not None else "torque"

    OPTIONAL_RANGES: ClassVar[tuple[str, ...]] = ("vb",)

    @classmethod
    def reply_dlc(cls, motor: MotorConfig) -> int:
        return int(motor.reply_dlc) if motor.reply_dlc is not None else 8

    @classmethod
    def validate(cls, motor: MotorConfig) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        need = ("p", "v", "kp", "kd", "t") + (("i",) if motor.reply_effort == "current" else ())
        for k in need:
            if k not in motor.ranges:
                out.append((f"ranges.{k}", "expected this range ([min, max]; it cannot be read back over CAN)"))
        extra = set(motor.ranges) - set(need) - set(cls.OPTIONAL_RANGES)
        if extra:
            out.append((f"ranges.{sorted(extra)[0]}",
                        f"unknown range for protocol {cls.name} (expected {', '.join(need + cls.OPTIONAL_RANGES)})"))
        if motor.reply_dlc is not None and motor.reply_dlc not in cls.REPLY_LENGTHS:
            out.append(("reply_dlc", f"expected one of {', '.join(map(str, cls.REPLY_LENGTHS))} for protocol "
                                     f"{cls.name}, got {motor.reply_dlc}"))
        if out:
            return out
        if motor.can_id > 0xFF:
            out.append(("id", f"expected <= 255 (MIT replies carry the id in one byte), got {motor.can_id}"))
        for k in ("kp", "kd"):
            if motor.ranges[k][0] != 0.0:
                out.append((f"ranges.{k}", f"expected a minimum of 0 (zero torque needs {k} = 0 exactly)"))
        r = mit.MitRanges.from_mapping(motor.ranges)
        t_lim = motor.torque_limit_Nm / motor.gear_ratio
        if not (r.t_min <= -t_lim and t_lim <= r.command_max("t")):
            out.append(("torque_limit_Nm",
                        f"expected the torque limit {motor.torque_limit_Nm:g} Nm inside the T range "
                        f"{r.t_min:g}..{r.command_max('t'):.4f} Nm (max minus the 2-LSB special-frame margin)"))
        return out

    def command(self, p, v, kp, kd, t_ff):
        lim = self.t_limit
        if lim is not None and t_ff == t_ff:
            t_ff = -lim if t_ff < -lim else (lim if t_ff > lim else t_ff)
        data = mit.pack_command(p, v, kp, kd, t_ff, self.ranges)
        t_u = ((data[6] & 0xF) << 8) | data[7]
        return Frame(self.can_id, data), t_u * self._t_span / 4095.0 + self._t_lo

    def torque(self, t_ff):
        # same arithmetic as mit.float_to_uint + the 2-LSB clamp, for the t field only
        if not (t_ff == t_ff and abs(t_ff) != float("inf")):
            raise ValueError(f"torque command is not finite ({t_ff!r})")
        lim = self.t_limit
        if lim is not None:                 # bring-up limit: below the T range, before encoding
            t_ff = -lim if t_ff < -lim else (lim if t_ff > lim else t_ff)
        x = self._t_lo if t_ff < self._t_lo else (self._t_hi if t_ff > self._t_hi else t_ff)
        t_u = int((x - self._t_lo) * 4095 / self._t_span)
        if t_u > self._t_cmd_max:
            t_u = self._t_cmd_max
        data = self._torque_prefix + bytes((t_u >> 8, t_u & 0xFF))
        return Frame(self.can_id, data), t_u * self._t_span / 4095.0 + self._t_lo

    def scan_frame(self, can_id: int) -> Frame | None:
        # zero gains, zero torque: code 2047 is ~0 Nm on any symmetric T range, and ignored
        # outright by a motor that is not in motor mode
        return Frame(int(can_id), self.zero_torque().data) if 1 <= can_id <= 0xFF else None

    def enter(self) -> Frame:
        return self._enter

    def exit(self) -> Frame:
        return self._exit

    def set_zero(self) -> Frame:
        return self._zero

    @classmethod
    def reply_key(cls, arbitration_id, data, master_id):
        if arbitration_id == master_id and len(data) in cls.REPLY_LENGTHS:
            return data[0]
        return None

    @property
    def key(self) -> int:
        return self.can_id

    def decode_reply(self, data) -> MotorReply:
        # inlined mit.unpack_reply (same formulas; the codec tests pin both)
        n = len(data)
        if n not in self.REPLY_LENGTHS:
            raise ValueError(f"{self.name} reply must be {' or '.join(map(str, self.REPLY_LENGTHS))} bytes, got {n}")
        d = data
        p0, ps = self.pos_map
        v0, vs = self.vel_map
        e0, es = self.torque_map
        p = ((d[1] << 8) | d[2]) * ps + p0
        v = ((d[3] << 4) | (d[4] >> 4)) * vs + v0
        e = (((d[4] & 0xF) << 8) | d[5]) * es + e0
        if n == 8:
            t = float(d[6] - mit.TEMPERATURE_OFFSET_C)
            return MotorReply(d[0], p, v, e, t, int(d[7]), None, (t,))
        if n == 7:
            b6 = d[6] * self._vb[1] + self._vb[0]
            if self._headroom:                  # bgkatz polled: v_max - v_ref, not a bus voltage
                return MotorReply(d[0], p, v, e, None, None, None, None, b6)
            return MotorReply(d[0], p, v, e, None, None, b6)
        return MotorReply(d[0], p, v, e, None, None)

    def classify(self, data) -> str:
        return mit.special_name(data) or "command"
