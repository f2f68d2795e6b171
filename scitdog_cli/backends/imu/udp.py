"""The IMU network bridge: any process (a vendor driver, a ROS node, the simulator) feeds the
control loop with UDP datagrams in one documented format.

Datagram (100 bytes, little-endian)::

    offset size  field
      0     4    magic b"SDIM"
      4     1    version (1)
      5     1    flags (0; reserved)
      6     2    reserved (0)
      8     4    seq, uint32: +1 per sample (gaps are counted as dropouts)
     12     8    t_sender_ns, int64: the sender's clock (logged, never compared with ours)
     20    32    quaternion w x y z, 4 float64: sensor -> world (world z up)
     52    24    angular rate x y z, 3 float64, rad/s, sensor frame
     76    24    specific force x y z, 3 float64, m/s^2, sensor frame (+9.81 z at rest, z up)

The receiver binds ``options.host`` (default 127.0.0.1: loopback only) and ``options.port``
(0: any free port; :attr:`UdpImu.address` says which). Datagrams of another length or magic
are counted as parse errors. :class:`UdpImuSender` is the sending side.
"""
from __future__ import annotations

import socket
import struct
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...errors import ScitdogError
from .base import ImuSource, register_imu

__all__ = ["UdpImu", "UdpImuSender", "pack_datagram", "unpack_datagram", "DATAGRAM", "MAGIC"]

MAGIC = b"SDIM"
DATAGRAM = struct.Struct("<4sBBHIq4d3d3d")
assert DATAGRAM.size == 100


def pack_datagram(seq: int, quat_wxyz, gyro_radps, acc_mps2, t_sender_ns: int | None = None) -> bytes:
    t = time.time_ns() if t_sender_ns is None else int(t_sender_ns)
    return DATAGRAM.pack(MAGIC, 1, 0, 0, seq & 0xFFFFFFFF, t, *map(float, quat_wxyz), *map(float, gyro_radps),
                         *map(float, acc_mps2))


def unpack_datagram(data: bytes):
    """``(seq, t_sender_ns, quat, gyro, acc)`` or None if it is not a version-1 datagram."""
    if len(data) != DATAGRAM.size:
        return None
    v = DATAGRAM.unpack(data)
    if v[0] != MAGIC or v[1] != 1:
        return None
    return v[4], v[5], np.array(v[6:10]), np.array(v[10:13]), np.array(v[13:16])


@register_imu("udp")
class UdpImu(ImuSource):
    """The bridge's receiving side (module docstring)."""

    def __init__(self, options: Mapping[str, Any] | None = None, **kw: Any) -> None:
        super().__init__(options, **kw)
        self.host = str(self.options.get("host", "127.0.0.1"))
        self.port = int(self.options.get("port", 0))
        self._sock: socket.socket | None = None
        self.t_sender_ns: int | None = None

    def start(self) -> None:
        if self._sock is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            raise ScitdogError(f"IMU bridge: cannot listen on udp {self.host}:{self.port}: {e}") from None
        s.setblocking(False)
        self._sock = s

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("the IMU bridge is not started")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def stop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def read_available(self):
        s = self._sock
        if s is None:
            return []
        out = []
        while True:
            try:
                data = s.recv(512)
            except (BlockingIOError, InterruptedError):
                break
            v = unpack_datagram(data)
            if v is None:
                self.stats.parse_errors += 1
                continue
            seq, t_sender, q, w, a = v
            self.t_sender_ns = t_sender
            out.append((q, w, a, seq))
        return out


class UdpImuSender:
    """Sends samples to a bridge at ``address`` (one datagram each, numbered)."""

    def __init__(self, address: tuple[str, int]):
        self.address = (str(address[0]), int(address[1]))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.seq = 0

    def send(self, quat_wxyz, gyro_radps, acc_mps2) -> None:
        self._sock.sendto(pack_datagram(self.seq, quat_wxyz, gyro_radps, acc_mps2), self.address)
        self.seq += 1

    def close(self) -> None:
        self._sock.close()
