"""MicroStrain MIP over a serial port: the 3DM-GX5-25 / 3DM-CX5-25 AHRS (and any MIP device
streaming the same fields), parsed byte-exact from the MIP data communications protocol.

Why this IMU: a research-grade AHRS that legged robots already use (the LORD MicroStrain
3DM-CX5-25 is the IMU of the MIT Mini Cheetah, whose motor boards and protocol SCIT Dog's CAN
side shares, and of ODRI's Solo); up to 1 kHz inertial data and a complementary-filter attitude
on the device; and an open, versioned binary protocol (MIP, documented by MicroStrain with an
MIT-licensed SDK) with a checksum on every packet, so a parser can be checked byte for byte.

Packet (all multi-byte values big-endian)::

    0x75 0x65 | descriptor set | payload length N | payload (N bytes) | checksum MSB, LSB

The payload is a run of fields ``[field length L (incl. these 2 bytes), field descriptor,
L - 2 data bytes]``. The checksum is the two-byte Fletcher sum over every byte from the first
sync byte to the end of the payload: ``c1 = (c1 + b) mod 256; c2 = (c2 + c1) mod 256``,
sent as ``c1, c2``.

Fields read (descriptor set 0x80, sensor data):

=====  =======================  ====================================================
0x04   scaled accelerometer     3 float32, x y z, in g (x 9.80665 here)
0x05   scaled gyroscope         3 float32, x y z, rad/s
0x0A   complementary-filter     4 float32 q0 q1 q2 q3 (scalar first), the rotation from
       quaternion               the sensor frame to NED: ``p_ned = q p_sensor q*``
=====  =======================  ====================================================

A packet of the sensor set with all three is one sample (other sets, e.g. the estimation
filter's 0x82, are parsed for their checksum and otherwise skipped). NED is turned into this
project's world (z up: a half turn about x); the sensor's mounting on the trunk is
``imu.mounting_rpy_rad`` (an upright MicroStrain, x forward and z down, is ``[pi, 0, 0]``).

Options (can.yaml ``imu.options``): ``device`` (``/dev/ttyACM0``, or a pyserial URL such as
``loop://``), ``baudrate`` (921600). The device must already stream these fields (set up with
MicroStrain's tools: message format and continuous data stream).
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np

from ...errors import ScitdogError
from .base import STANDARD_GRAVITY_MPS2, ImuSource, quat_mul, register_imu

__all__ = ["MipImu", "MipParser", "mip_checksum", "mip_packet", "decode_fields", "SYNC1", "SYNC2",
           "SENSOR_SET", "ACCEL_SCALED", "GYRO_SCALED", "COMP_QUATERNION"]

SYNC1, SYNC2 = 0x75, 0x65
SENSOR_SET = 0x80
ACCEL_SCALED, GYRO_SCALED, COMP_QUATERNION = 0x04, 0x05, 0x0A
#: NED -> world (z up): a half turn about x
Q_WORLD_NED = np.array([0.0, 1.0, 0.0, 0.0])


def mip_checksum(data: bytes | bytearray) -> bytes:
    """The two-byte Fletcher checksum of ``data`` (sync bytes through the payload)."""
    c1 = c2 = 0
    for b in data:
        c1 = (c1 + b) & 0xFF
        c2 = (c2 + c1) & 0xFF
    return bytes((c1, c2))


def mip_packet(descriptor_set: int, fields: Iterable[tuple[int, bytes]]) -> bytes:
    """A MIP packet of ``(field descriptor, field data)`` fields, checksum appended."""
    payload = b"".join(bytes((len(d) + 2, desc)) + d for desc, d in fields)
    if len(payload) > 255:
        raise ValueError("a MIP payload holds at most 255 bytes")
    head = bytes((SYNC1, SYNC2, descriptor_set, len(payload))) + payload
    return head + mip_checksum(head)


class MipParser:
    """Bytes in, ``(descriptor set, payload)`` of every packet with a valid checksum out; bytes
    before a sync, and packets whose checksum fails, are dropped and counted."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.checksum_errors = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes | bytearray) -> Iterator[tuple[int, bytes]]:
        buf = self._buf
        buf += data
        while True:
            i = buf.find(bytes((SYNC1, SYNC2)))
            if i < 0:
                keep = 1 if buf and buf[-1] == SYNC1 else 0
                self.skipped_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return
            if i:
                self.skipped_bytes += i
                del buf[:i]
            if len(buf) < 4:
                return
            n = buf[3]
            total = 4 + n + 2
            if len(buf) < total:
                return
            packet = bytes(buf[:total])
            if mip_checksum(packet[:-2]) != packet[-2:]:
                self.checksum_errors += 1
                del buf[:2]                 # resynchronise after the bad sync pair
                continue
            del buf[:total]
            yield packet[2], packet[4:4 + n]


def decode_fields(payload: bytes) -> dict[int, bytes]:
    """``{field descriptor: field data}`` of a payload (ValueError if the lengths do not add up)."""
    out: dict[int, bytes] = {}
    i = 0
    while i < len(payload):
        ln = payload[i]
        if ln < 2 or i + ln > len(payload):
            raise ValueError(f"MIP field length {ln} at offset {i} does not fit the payload ({len(payload)} bytes)")
        out[payload[i + 1]] = payload[i + 2:i + ln]
        i += ln
    return out


@register_imu("mip")
class MipImu(ImuSource):
    """A MicroStrain MIP device on a serial port (module docstring). A packet becomes a sample
    when it carries the accelerometer, the gyroscope and a quaternion."""

    def __init__(self, options: Mapping[str, Any] | None = None, **kw: Any) -> None:
        super().__init__(options, **kw)
        self.device = str(self.options.get("device", "/dev/ttyACM0"))
        self.baudrate = int(self.options.get("baudrate", 921600))
        self.parser = MipParser()
        self._port = None

    def start(self) -> None:
        if self._port is not None:
            return
        try:
            import serial
        except ImportError:
            raise ScitdogError("the MIP IMU needs pyserial: pip install 'scitdog[hw]'") from None
        try:
            self._port = serial.serial_for_url(self.device, baudrate=self.baudrate, timeout=0)
        except (serial.SerialException, ValueError, OSError) as e:
            raise ScitdogError(f"cannot open the IMU's serial port {self.device}: {e}") from None

    def stop(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            finally:
                self._port = None

    @property
    def port(self):
        """The open pyserial port (None before :meth:`start`)."""
        return self._port

    def read_available(self):
        port = self._port
        if port is None:
            return []
        n = port.in_waiting
        data = port.read(n) if n else b""
        errors = self.parser.checksum_errors
        out = [s for s in (self.sample(ds, pl) for ds, pl in self.parser.feed(data)) if s is not None]
        self.stats.parse_errors += self.parser.checksum_errors - errors
        return out

    def sample(self, descriptor_set: int, payload: bytes):
        """A sensor-frame reading ``(q_world_sensor, gyro, acc, None)`` from one packet's payload,
        or None if it does not hold all three."""
        try:
            f = decode_fields(payload)
        except ValueError:
            self.stats.parse_errors += 1
            return None
        quat = None
        if descriptor_set == SENSOR_SET:
            if len(f.get(ACCEL_SCALED, b"")) != 12 or len(f.get(GYRO_SCALED, b"")) != 12:
                return None
            acc = np.array(struct.unpack(">3f", f[ACCEL_SCALED])) * STANDARD_GRAVITY_MPS2
            gyro = np.array(struct.unpack(">3f", f[GYRO_SCALED]), dtype=float)
            if len(f.get(COMP_QUATERNION, b"")) == 16:
                quat = np.array(struct.unpack(">4f", f[COMP_QUATERNION]), dtype=float)
        else:
            return None
        if quat is None:
            return None
        return quat_mul(Q_WORLD_NED, quat), gyro, acc, None
