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
``restart_after_s`` after a bus-off, the controller restarts this long later (SocketCAN's
                ``restart-ms``): a ``CAN_ERR_RESTARTED`` error frame arrives and sends work
                again (None: the bus stays off)
``error_passive_at`` after this many sends the controller reports error-passive (TX and RX
                passive, with the error counters) and keeps working
``down``        the interface is down from the start: every send raises ENETDOWN, nothing
                is received (an adapter whose link was never set up)
``tx_queue``    model the driver's TX queue of this many frames draining at ``bitrate``
                (8-byte frames, worst-case stuffing): a send finding it full raises ENOBUFS,
                as socketcan does (0: no queue model)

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
from collections.abc import Callable, Iterable

import can

from .bus import CAN_ERR_BUSOFF, CAN_ERR_CNT, CAN_ERR_CRTL, CAN_ERR_RESTARTED

__all__ = ["FaultInjectingBus", "mit_reply_id"]


def mit_reply_id(msg: can.Message) -> int | None:
    """Motor id of an MIT reply (byte 0 of a 6/7/8-byte frame), else None (Damiao replies:
    pass ``reply_id=lambda m: m.data[0] & 0xF``)."""
    return msg.data[0] if len(msg.data) in (6, 7, 8) else None


class FaultInjectingBus(can.BusABC):
    """See module docstring."""

    def __init__(self, inner_bus: can.BusABC, seed: int, drop: float = 0.0, delay_s: float = 0.0,
                 duplicate: float = 0.0, corrupt: float = 0.0, silence_ids: Iterable[int] = (),
                 bus_error_at: int | None = None, *, enobufs: float = 0.0, directions: str = "rx",
                 reply_id: Callable[[can.Message], int | None] = mit_reply_id,
                 restart_after_s: float | None = None, error_passive_at: int | None = None,
                 down: bool = False, tx_queue: int = 0, bitrate: int = 1_000_000, **kwargs):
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
        self.restart_after_s = restart_after_s
        self.error_passive_at = error_passive_at
        self.down = bool(down)
        self.tx_queue = int(tx_queue)
        self._frame_s = 135 / float(bitrate)          # 8-byte frame, worst-case stuffing
        self._tx_done: deque[float] = deque()          # completion times of queued frames
        self._restart_at: float | None = None
        self._passive_sent = False
        self.counts: Counter[str] = Counter()
        super().__init__(channel=getattr(inner_bus, "channel_info", "fault"), **kwargs)
        self.channel_info = f"fault-injecting({getattr(inner_bus, 'channel_info', inner_bus)})"
        self._filters_ready = True            # from now on set_filters goes to the wrapped bus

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

    def _maybe_restart(self) -> None:
        if self.bus_off and self._restart_at is not None and time.perf_counter() >= self._restart_at:
            self.bus_off = False
            self._restart_at = None
            self.bus_error_at = None                   # one bus-off per configured fault
            self.counts["restarted"] += 1
            self._ready.append(can.Message(timestamp=time.time(), is_error_frame=True,
                                           arbitration_id=CAN_ERR_RESTARTED, data=bytes(8)))

    def _queue_full(self) -> bool:
        """TX queue model: frames leave one wire time apart; True if ``tx_queue`` are waiting."""
        now = time.perf_counter()
        q = self._tx_done
        while q and q[0] <= now:
            q.popleft()
        if len(q) >= self.tx_queue:
            return True
        q.append(max(now, q[-1] if q else now) + self._frame_s)
        return False

    # ------------------------------------------------------------------ BusABC
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        if self.down:
            self.counts["netdown"] += 1
            raise can.CanOperationError("Failed to transmit: Network is down (injected: link down)",
                                        error_code=errno.ENETDOWN)
        self._maybe_restart()
        if self.bus_error_at is not None and self.sends > self.bus_error_at:
            if not self.bus_off:
                self.bus_off = True
                self.counts["bus_off"] += 1
                self._error_frames()
                if self.restart_after_s is not None:
                    self._restart_at = time.perf_counter() + self.restart_after_s
            self.counts["netdown"] += 1
            raise can.CanOperationError("Failed to transmit: Network is down (injected bus-off)",
                                        error_code=errno.ENETDOWN)
        if self.error_passive_at is not None and self.sends > self.error_passive_at and not self._passive_sent:
            self._passive_sent = True
            self.counts["error_passive"] += 1
            # CRTL: rx + tx passive; CNT: tx error count 128, rx error count 130 (bytes 6, 7)
            self._ready.append(can.Message(timestamp=time.time(), is_error_frame=True,
                                           arbitration_id=CAN_ERR_CRTL | CAN_ERR_CNT,
                                           data=bytes([0, 0x30, 0, 0, 0, 0, 128, 130])))
        if self.tx_queue and self._queue_full():
            self.counts["enobufs"] += 1
            raise can.CanOperationError("Failed to transmit: No buffer space available (TX queue full)",
                                        error_code=errno.ENOBUFS)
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
            self._maybe_restart()
            self._release_due()
            if self._ready:
                return self._ready.popleft(), False
            if self.bus_off or self.down:         # a bus-off controller receives nothing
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

    def _apply_filters(self, filters) -> None:
        # BusABC's constructor applies (no) filters too: that must not clear the wrapped bus's
        if getattr(self, "_filters_ready", False):
            self._inner.set_filters(filters)      # receive filters are the wrapped bus's

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()
