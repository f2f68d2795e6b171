"""The IMU interface: plugins chosen by name (like the motor protocols), samples in the body
frame, and the rate / age / dropout bookkeeping every source shares.

An :class:`ImuSource` is polled by the control loop once a cycle (:meth:`ImuSource.poll`,
non-blocking: it takes whatever arrived since the last poll and returns the newest sample).
Orientation conventions at this interface: a quaternion ``(w, x, y, z)`` rotating vectors from
the body frame to the world frame (world z up, the simulator's and the controller's
convention), angular rate and specific force in the body frame. Sources convert from their
device's frames; the sensor's mounting on the trunk (``mounting_rpy_rad``, sensor -> body) is
applied here (:func:`to_body`).

Built-in plugins: ``udp`` (a bridge any IMU process can feed, :mod:`.udp`) and ``mip``
(MicroStrain MIP over a serial port, :mod:`.mip`). Others register with :func:`register_imu`
or through the ``scitdog.imus`` entry-point group.
"""
from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ...registry import PluginTable
from ..can.timing import MONOTONIC, Clock

__all__ = ["ImuSample", "ImuSource", "ImuStats", "register_imu", "get_imu", "imu_names", "IMUS", "quat_mul", "quat_conj",
           "quat_from_rpy", "rotate", "to_body", "ENTRY_POINT_GROUP", "STANDARD_GRAVITY_MPS2"]

ENTRY_POINT_GROUP = "scitdog.imus"
#: the standard gravity (CGPM 1901), for sensors that report specific force in g
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass
class ImuSample:
    """One IMU reading in the body frame (see the module docstring for the conventions)."""

    t_host_ns: int                       # when the host received it (the source's clock)
    quat_wxyz: np.ndarray                # body -> world
    gyro_radps: np.ndarray               # body frame
    acc_mps2: np.ndarray                 # specific force, body frame
    seq: int | None = None               # the sender's sequence number, if it has one


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of ``(w, x, y, z)`` quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` as a quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q v q*``: the vector ``v`` rotated by the unit quaternion ``q``."""
    p = np.array([0.0, v[0], v[1], v[2]])
    return quat_mul(quat_mul(q, p), quat_conj(q))[1:]


def to_body(q_world_sensor: np.ndarray, gyro_s: np.ndarray, acc_s: np.ndarray,
            q_body_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sensor-frame reading in the body frame, the sensor mounted as ``q_body_sensor``
    (sensor -> body): ``q_wb = q_ws q_bs*``, ``w_b = q_bs w_s``, ``a_b = q_bs a_s``."""
    q = quat_mul(q_world_sensor, quat_conj(q_body_sensor))
    q = q / np.linalg.norm(q)
    return q, rotate(q_body_sensor, gyro_s), rotate(q_body_sensor, acc_s)


@dataclass
class ImuStats:
    """Rate, age and dropouts from the arrival times (and sequence numbers, when the sender
    numbers its samples). A dropout is a missing sample: a sequence gap, or (without sequence
    numbers) an arrival gap longer than 1.5 nominal periods (counted as the samples the gap
    could have held)."""

    nominal_rate_hz: float
    samples: int = 0
    dropouts: int = 0
    parse_errors: int = 0
    rate_hz: float = 0.0
    last_ns: int | None = None
    last_seq: int | None = None
    _ema_dt_s: float = field(default=0.0, repr=False)

    def arrived(self, t_ns: int, seq: int | None = None) -> None:
        period = 1.0 / self.nominal_rate_hz
        if self.last_ns is not None:
            dt = (t_ns - self.last_ns) / 1e9
            if seq is not None and self.last_seq is not None:
                gap = (seq - self.last_seq) & 0xFFFFFFFF
                if 1 < gap < 0x80000000:
                    self.dropouts += gap - 1
            elif dt > 1.5 * period:
                self.dropouts += int(round(dt / period)) - 1
            if dt > 0:
                self._ema_dt_s = dt if self._ema_dt_s == 0.0 else 0.95 * self._ema_dt_s + 0.05 * dt
                self.rate_hz = 1.0 / self._ema_dt_s
        self.samples += 1
        self.last_ns = t_ns
        if seq is not None:
            self.last_seq = seq

    def age_s(self, now_ns: int) -> float:
        return math.inf if self.last_ns is None else (now_ns - self.last_ns) / 1e9

    def as_dict(self, now_ns: int) -> dict[str, float]:
        return {"samples": self.samples, "dropouts": self.dropouts, "parse_errors": self.parse_errors,
                "rate_hz": self.rate_hz, "age_s": self.age_s(now_ns)}


class ImuSource(abc.ABC):
    """One IMU. ``options``: the plugin's settings (can.yaml ``imu.options``); ``rate_hz``: the
    rate the device is set to send at; ``mounting_rpy_rad``: sensor -> body."""

    name: ClassVar[str] = "abstract"

    def __init__(self, options: Mapping[str, Any] | None = None, *, rate_hz: float = 500.0,
                 mounting_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0), clock: Clock = MONOTONIC):
        self.options = dict(options or {})
        self.clock = clock
        self.stats = ImuStats(float(rate_hz))
        self.q_body_sensor = quat_from_rpy(*mounting_rpy_rad)
        self.latest: ImuSample | None = None

    @abc.abstractmethod
    def start(self) -> None:
        """Open the device (raises ScitdogError with one line if it cannot)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Close it (idempotent)."""

    @abc.abstractmethod
    def read_available(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int | None]]:
        """Every complete reading that arrived since the last call, sensor frame:
        ``(q_world_sensor, gyro, acc, seq)`` (non-blocking)."""

    def poll(self) -> ImuSample | None:
        """Take what arrived; the newest sample in the body frame (None if nothing new)."""
        got = self.read_available()
        if not got:
            return None
        now = self.clock.now_ns()
        for _, _, _, seq in got:
            self.stats.arrived(now, seq)
        q, w, a, seq = got[-1]
        qb, wb, ab = to_body(np.asarray(q, float), np.asarray(w, float), np.asarray(a, float), self.q_body_sensor)
        self.latest = ImuSample(now, qb, wb, ab, seq)
        return self.latest

    def __enter__(self) -> ImuSource:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


#: the IMU plugins by name; the built-in ones (``mip``, ``udp``) are imported by name on the first
#: lookup (they register on import; they import this module, so a name table, not an import circle)
IMUS = PluginTable("IMU plugin", ImuSource, package=__package__, builtin=("mip", "udp"), group=ENTRY_POINT_GROUP,
                   refusal="register_imu expects an ImuSource subclass", unknown=" or none")


def register_imu(name: str) -> Callable[[type[ImuSource]], type[ImuSource]]:
    """Class decorator: make an :class:`ImuSource` available under ``name``."""
    return IMUS.register(name)


def imu_names() -> list[str]:
    return IMUS.names()


def get_imu(name: str) -> type[ImuSource]:
    """The IMU plugin registered as ``name`` (KeyError naming the known ones otherwise)."""
    return IMUS.get(name)
