"""A set of python-can buses (one per leg) with the error handling the hot path needs.

* ``send`` never raises for bus trouble: ``can.CanOperationError`` (socketcan returns ENOBUFS
  "No buffer space available" at once when the TX queue is full, ENETDOWN when the interface
  is down / bus-off) and ``OSError`` are counted per bus and reported as ``False``. A lost
  command shows up one cycle later as a missed reply, which the backend's fault logic handles.
* ``recv`` returns data frames only. Error frames (socketcan delivers controller errors as
  frames with ``is_error_frame``; the class bits of ``linux/can/error.h`` are in the
  arbitration id) are decoded, counted and logged; bus-off sets a flag the backend latches on.
* Every frame sent or received goes to the optional ``logger(kind, t_ns, bus, arbitration_id,
  data)``: ``'tx'`` (handed to the driver), ``'tx_failed'`` (send raised), ``'rx'`` (data
  frame), ``'error'`` (error frame). ``t_ns`` is epoch ns: the driver's receive timestamp for
  received frames, ``time.time_ns()`` at send for sent ones. A raising logger is counted, never
  allowed to break the loop.
* Controller state: error frames carrying ``CAN_ERR_CRTL`` (warning, passive, back to active),
  bus-off and restarted update :attr:`BusCounters.state` (``active``, ``warning``, ``passive``,
  ``bus-off``); every change calls ``on_state(bus, old, new, info)`` (the backend logs it as an
  event). ``reopen(b)`` closes and opens one bus again (after a bus-off restart).
"""
from __future__ import annotations

import errno
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import can

from ...errors import HardwareFault
from .config import BusConfig

__all__ = ["BusSet", "BusCounters", "ErrorFrameInfo", "decode_error_frame", "FrameLogger",
           "CAN_ERR_BUSOFF", "CAN_ERR_CRTL", "CAN_ERR_RESTARTED"]

FrameLogger = Callable[[str, int, int, int, bytes], None]

# linux/can/error.h: error class bits (in can_id of an error frame)
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
_CLASSES = ((CAN_ERR_TX_TIMEOUT, "tx_timeout"), (CAN_ERR_LOSTARB, "lost_arbitration"),
            (CAN_ERR_CRTL, "controller"), (CAN_ERR_PROT, "protocol"), (CAN_ERR_TRX, "transceiver"),
            (CAN_ERR_ACK, "no_ack"), (CAN_ERR_BUSOFF, "bus_off"), (CAN_ERR_BUSERROR, "bus_error"),
            (CAN_ERR_RESTARTED, "restarted"), (CAN_ERR_CNT, "counters"))
# data[1] controller status (CAN_ERR_CRTL)
_CRTL = ((0x01, "rx_overflow"), (0x02, "tx_overflow"), (0x04, "rx_warning"), (0x08, "tx_warning"),
         (0x10, "rx_passive"), (0x20, "tx_passive"), (0x40, "active"))


class ErrorFrameInfo(NamedTuple):
    classes: tuple[str, ...]
    controller: tuple[str, ...]
    bus_off: bool
    restarted: bool
    tx_error_count: int | None
    rx_error_count: int | None

    def describe(self) -> str:
        s = ",".join(self.classes) or "unspecified"
        if self.controller:
            s += " (" + ",".join(self.controller) + ")"
        if self.tx_error_count is not None:
            s += f" tec={self.tx_error_count} rec={self.rx_error_count}"
        return s


def decode_error_frame(msg: can.Message) -> ErrorFrameInfo:
    """Decode a SocketCAN error frame (``linux/can/error.h``)."""
    cid = msg.arbitration_id
    d = bytes(msg.data) + bytes(8)
    classes = tuple(name for bit, name in _CLASSES if cid & bit)
    crtl = tuple(name for bit, name in _CRTL if (cid & CAN_ERR_CRTL) and d[1] & bit)
    cnt = bool(cid & CAN_ERR_CNT)
    return ErrorFrameInfo(classes, crtl, bool(cid & CAN_ERR_BUSOFF), bool(cid & CAN_ERR_RESTARTED),
                          d[6] if cnt else None, d[7] if cnt else None)


@dataclass
class BusCounters:
    tx_frames: int = 0
    rx_frames: int = 0
    tx_errors: int = 0         # every failed send (includes the two below)
    tx_enobufs: int = 0        # ENOBUFS: driver TX queue full
    tx_netdown: int = 0        # ENETDOWN: interface down / bus-off
    rx_errors: int = 0         # recv raised
    error_frames: int = 0
    bus_off: int = 0           # bus-off error frames seen
    error_passive: int = 0     # transitions into error-passive
    restarts: int = 0          # controller restarted (after bus-off)
    state: str = "active"      # active | warning | passive | bus-off
    last_error: str = ""
    bus_off_pending: bool = field(default=False, repr=False)


class BusSet:
    """The host's buses; index ``b`` is the position in the CAN config's ``buses`` list."""

    def __init__(self, buses: Sequence[can.BusABC], names: Sequence[str], *,
                 logger: FrameLogger | None = None, send_timeout_s: float = 0.0005,
                 on_state: Callable[[int, str, str, ErrorFrameInfo], None] | None = None,
                 opener: Callable[[int], can.BusABC] | None = None):
        if len(buses) != len(names):
            raise ValueError("one name per bus")
        self.buses = list(buses)
        self.names = list(names)
        self.logger = logger
        self.on_state = on_state
        self._opener = opener
        self.send_timeout_s = float(send_timeout_s)
        self.counters = [BusCounters() for _ in self.buses]
        self.logger_errors = 0
        self.closed = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(cls, configs: Sequence[BusConfig],
             factory: Callable[[BusConfig, int], can.BusABC] | None = None,
             wrap: Callable[[int, can.BusABC], can.BusABC] | None = None,
             filters: Sequence[list[dict] | None] | None = None, **kw) -> BusSet:
        """Open every bus (``factory(cfg, index)``, default ``can.Bus(**cfg.bus_kwargs(filters))``
        with python-can receive filters ``filters[index]``).

        On any failure the already opened buses are closed and HardwareFault is raised.
        ``wrap(index, bus)`` may wrap each opened bus (fault injection, simulation stepping).
        """

        def open_one(i: int) -> can.BusABC:
            c = configs[i]
            try:
                if factory is not None:
                    bus = factory(c, i)
                else:
                    bus = can.Bus(**c.bus_kwargs(filters[i] if filters is not None else None))
            except (can.CanError, OSError, ValueError, ImportError) as e:
                raise HardwareFault(f"cannot open CAN bus {c.name} ({c.interface} {c.channel}): {e}") from e
            return wrap(i, bus) if wrap is not None else bus

        opened: list[can.BusABC] = []
        try:
            for i in range(len(configs)):
                opened.append(open_one(i))
        except BaseException:
            for b in opened:
                try:
                    b.shutdown()
                except Exception:
                    pass
            raise
        return cls(opened, [c.name for c in configs], opener=open_one, **kw)

    def reopen(self, b: int) -> bool:
        """Close bus ``b`` and open it again (False if this set cannot or the open failed)."""
        if self._opener is None:
            return False
        try:
            self.buses[b].shutdown()
        except Exception:
            pass
        try:
            self.buses[b] = self._opener(b)
        except (HardwareFault, can.CanError, OSError):
            return False
        return True

    def _set_state(self, b: int, new: str, info: ErrorFrameInfo) -> None:
        c = self.counters[b]
        old = c.state
        if new == old:
            return
        c.state = new
        if new == "passive":
            c.error_passive += 1
        if self.on_state is not None:
            try:
                self.on_state(b, old, new, info)
            except Exception:
                self.logger_errors += 1

    # ------------------------------------------------------------------ logging
    def _log(self, kind: str, t_ns: int, b: int, arb: int, data: bytes) -> None:
        if self.logger is not None:
            try:
                self.logger(kind, t_ns, b, arb, data)
            except Exception:
                self.logger_errors += 1

    # ------------------------------------------------------------------ send / recv
    def send(self, b: int, arbitration_id: int, data: bytes, *, extended: bool = False,
             timeout: float | None = None) -> bool:
        """Send one frame; False (counted, logged as ``tx_failed``) if the driver refused it."""
        c = self.counters[b]
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended)
        try:
            self.buses[b].send(msg, timeout=self.send_timeout_s if timeout is None else timeout)
        except (can.CanError, OSError) as e:
            c.tx_errors += 1
            code = getattr(e, "error_code", None) or getattr(e, "errno", None)
            if code == errno.ENOBUFS:
                c.tx_enobufs += 1
            elif code == errno.ENETDOWN:
                c.tx_netdown += 1
            c.last_error = f"send: {e}"
            self._log("tx_failed", time.time_ns(), b, arbitration_id, bytes(data))
            return False
        c.tx_frames += 1
        self._log("tx", time.time_ns(), b, arbitration_id, bytes(data))
        return True

    def recv(self, b: int, timeout: float) -> can.Message | None:
        """Next data frame on bus ``b`` within ``timeout`` s (0: only what is already queued)."""
        bus = self.buses[b]
        c = self.counters[b]
        end = time.perf_counter() + max(0.0, timeout)
        left = max(0.0, timeout)
        while True:
            try:
                msg = bus.recv(timeout=left)
            except (can.CanError, OSError) as e:
                c.rx_errors += 1
                c.last_error = f"recv: {e}"
                return None
            if msg is None:
                return None
            t_ns = int(msg.timestamp * 1e9) if msg.timestamp else time.time_ns()
            if msg.is_error_frame:
                info = decode_error_frame(msg)
                c.error_frames += 1
                c.last_error = "error frame: " + info.describe()
                if info.bus_off:
                    c.bus_off += 1
                    c.bus_off_pending = True
                    self._set_state(b, "bus-off", info)
                elif info.restarted:
                    c.restarts += 1
                    self._set_state(b, "active", info)
                elif info.controller:
                    ctl = info.controller
                    if "rx_passive" in ctl or "tx_passive" in ctl:
                        self._set_state(b, "passive", info)
                    elif "rx_warning" in ctl or "tx_warning" in ctl:
                        self._set_state(b, "warning", info)
                    elif "active" in ctl:
                        self._set_state(b, "active", info)
                self._log("error", t_ns, b, msg.arbitration_id, bytes(msg.data))
            else:
                c.rx_frames += 1
                self._log("rx", t_ns, b, msg.arbitration_id, bytes(msg.data))
                return msg
            left = end - time.perf_counter()
            if left <= 0:
                left = 0.0          # keep draining what is queued, without waiting

    def drain(self, b: int, limit: int = 64) -> list[can.Message]:
        """Everything already queued on bus ``b`` (non-blocking, at most ``limit`` frames)."""
        out = []
        for _ in range(limit):
            m = self.recv(b, 0.0)
            if m is None:
                break
            out.append(m)
        return out

    def take_bus_off(self) -> list[int]:
        """Indices of buses that reported bus-off since the last call."""
        out = []
        for i, c in enumerate(self.counters):
            if c.bus_off_pending:
                c.bus_off_pending = False
                out.append(i)
        return out

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for b in self.buses:
            try:
                b.shutdown()
            except Exception:
                pass

    def totals(self) -> dict[str, int]:
        keys = ("tx_frames", "rx_frames", "tx_errors", "tx_enobufs", "tx_netdown", "rx_errors",
                "error_frames", "bus_off", "error_passive", "restarts")
        return {k: sum(getattr(c, k) for c in self.counters) for k in keys}
