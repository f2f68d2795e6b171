"""Fault injection: a seeded, reproducible ``can.BusABC`` wrapper around the host's bus.

Faults on the receive path (the motors' replies) by default, ``directions='tx'``/``'both'``
apply drop/duplicate/corrupt to sent frames too:

``drop``        probability a frame is lost
``delay_s``     every received frame is held this long before delivery (late replies)
``duplicate``   probability a frame is delivered twice
``corrupt``     probability one random data bit is flipped (CAN's CRC makes this rare on a real
                wire; it tests the host's plausibility checks, not the link)
``silence_ids`` motors that are disconnected from the start: frames to them vanish and their
                replies never arrive; :meth:`FaultInjectingBus.silence` disconnects one later
``enobufs``     probability ``send`` raises ``can.CanOperationError`` with ``errno.ENOBUFS``,
                as socketcan does when the TX queue is full
``bus_error_at`` after this many ``send`` calls the bus goes bus-off: error frames
                (error-passive, then bus-off, as the controller reports them) are received,
                and every later send raises ``CanOperationError`` with ``errno.ENETDOWN``

Replies are matched to motors by ``reply_id(msg)`` (MIT: byte 0 of a frame to the master id).
The same seed, the same calls -> the same faults. ``counts`` tallies what was injected.
"""
from __future__ import annotations

import errno
import heapq
import itertools
import random
import time
from collections import Counter, deque
from typing import Callable, Iterable

import can

from .bus import CAN_ERR_BUSOFF, CAN_ERR_CRTL

__all__ = ["FaultInjectingBus", "mit_reply_id"]


def mit_reply_id(msg: can.Message) -> int | None:
    """Motor id of an MIT reply (byte 0 of a 6/8-byte frame), else None."""
    return msg.data[0] if len(msg.data) in (6, 8) else None


class FaultInjectingBus(can.BusABC):
    """See module docstring."""

    def __init__(self, inner_bus: can.BusABC, seed: int, drop: float = 0.0, delay_s: float = 0.0,
                 duplicate: float = 0.0, corrupt: float = 0.0, silence_ids: Iterable[int] = (),
                 bus_error_at: int | None = None, *, enobufs: float = 0.0, directions: str = "rx",
                 reply_id: Callable[[can.Message], int | None] = mit_reply_id, **kwargs):
        for name, p in (("drop", drop), ("duplicate", duplicate), ("corrupt", corrupt), ("enobufs", enobufs)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability, got {p}")
        if directions not in ("rx", "tx", "both"):
            raise ValueError("directions must be 'rx', 'tx' or 'both'")
        self._inner = inner_bus
        self._rng = random.Random(seed)
        self.drop, self.delay_s, self.duplicate, self.corrupt = drop, delay_s, duplicate, corrupt
        self.enobufs = enobufs
        self.bus_error_at = bus_error_at
        self._rx_faults = directions in ("rx", "both")
        self._tx_faults = directions in ("tx", "both")
        self._reply_id = reply_id
        self._silent: set[int] = set(int(i) for i in silence_ids)
        self._silence_after: dict[int, int] = {}
        self._held: list[tuple[float, int, can.Message]] = []   # (release time, seq, msg)
        self._seq = itertools.count()
        self._ready: deque[can.Message] = deque()
        self.sends = 0
        self.bus_off = False
        self.counts: Counter[str] = Counter()
        super().__init__(channel=getattr(inner_bus, "channel_info", "fault"), **kwargs)
        self.channel_info = f"fault-injecting({getattr(inner_bus, 'channel_info', inner_bus)})"

    # ------------------------------------------------------------------ control
    def silence(self, motor_id: int, after_n: int = 0) -> None:
        """Disconnect ``motor_id`` after ``after_n`` more frames sent to it have gone through."""
        if after_n <= 0:
            self._silent.add(int(motor_id))
        else:
            self._silence_after[int(motor_id)] = int(after_n)

    def unsilence(self, motor_id: int) -> None:
        self._silent.discard(int(motor_id))
        self._silence_after.pop(int(motor_id), None)

    @property
    def silenced(self) -> frozenset[int]:
        return frozenset(self._silent)

    # ------------------------------------------------------------------ helpers
    def _flip(self, msg: can.Message) -> can.Message:
        data = bytearray(msg.data)
        if data:
            bit = self._rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
        out = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                          is_extended_id=msg.is_extended_id, data=data, channel=msg.channel)
        return out

    def _error_frames(self) -> None:
        now = time.time()
        # controller: TX error-passive, then bus-off (linux/can/error.h classes)
        self._ready.append(can.Message(timestamp=now, is_error_frame=True, arbitration_id=CAN_ERR_CRTL,
                                       data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0])))
        self._ready.append(can.Message(timestamp=now, is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF,
                                       data=bytes(8)))

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        if self.bus_error_at is not None and self.sends > self.bus_error_at:
            if not self.bus_off:
                self.bus_off = True
                self.counts["bus_off"] += 1
                self._error_frames()
            self.counts["netdown"] += 1
            raise can.CanOperationError("Failed to transmit: Network is down (injected bus-off)",
                                        error_code=errno.ENETDOWN)
        if self.enobufs and self._rng.random() < self.enobufs:
            self.counts["enobufs"] += 1
            raise can.CanOperationError("Failed to transmit: No buffer space available (injected)",
                                        error_code=errno.ENOBUFS)
        mid = msg.arbitration_id
        if mid in self._silence_after:
            if self._silence_after[mid] > 0:
                self._silence_after[mid] -= 1          # this one still goes through
            else:
                del self._silence_after[mid]
                self._silent.add(mid)
                self.counts["silence_started"] += 1
        if mid in self._silent:
            self.counts["silenced_tx"] += 1
            return
        if self._tx_faults:
            r_drop, r_corrupt, r_dup = self._rng.random(), self._rng.random(), self._rng.random()
            if r_drop < self.drop:
                self.counts["dropped_tx"] += 1
                return
            if r_corrupt < self.corrupt:
                msg = self._flip(msg)
                self.counts["corrupted_tx"] += 1
            self._inner.send(msg, timeout)
            if r_dup < self.duplicate:
                self.counts["duplicated_tx"] += 1
                self._inner.send(msg, timeout)
            return
        self._inner.send(msg, timeout)

    def _accept(self, msg: can.Message) -> None:
        """Apply the receive-path faults to one frame from the inner bus."""
        if msg.is_error_frame:
            self._ready.append(msg)
            return
        rid = self._reply_id(msg)
        if rid is not None and rid in self._silent:
            self.counts["silenced_rx"] += 1
            return
        if not self._rx_faults:
            self._ready.append(msg)
            return
        r_drop, r_corrupt, r_dup = self._rng.random(), self._rng.random(), self._rng.random()
        if r_drop < self.drop:
            self.counts["dropped_rx"] += 1
            return
        if r_corrupt < self.corrupt:
            msg = self._flip(msg)
            self.counts["corrupted_rx"] += 1
        copies = 2 if r_dup < self.duplicate else 1
        if copies == 2:
            self.counts["duplicated_rx"] += 1
        for _ in range(copies):
            if self.delay_s > 0:
                self.counts["delayed_rx"] += 1
                heapq.heappush(self._held, (time.perf_counter() + self.delay_s, next(self._seq), msg))
            else:
                self._ready.append(msg)

    def _release_due(self) -> None:
        now = time.perf_counter()
        while self._held and self._held[0][0] <= now:
            self._ready.append(heapq.heappop(self._held)[2])

    def _recv_internal(self, timeout):
        end = None if timeout is None else time.perf_counter() + timeout
        while True:
            self._release_due()
            if self._ready:
                return self._ready.popleft(), False
            if self.bus_off:                      # a bus-off controller receives nothing
                if end is None:
                    time.sleep(0.01)
                    continue
                left = end - time.perf_counter()
                if left > 0:
                    time.sleep(left)
                return None, False
            left = None if end is None else max(0.0, end - time.perf_counter())
            if self._held:
                until_release = max(0.0, self._held[0][0] - time.perf_counter())
                left = until_release if left is None else min(left, until_release)
            msg = self._inner.recv(timeout=left)
            if msg is not None:
                self._accept(msg)
                continue
            if end is not None and time.perf_counter() >= end:
                self._release_due()
                if self._ready:
                    return self._ready.popleft(), False
                return None, False

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()
