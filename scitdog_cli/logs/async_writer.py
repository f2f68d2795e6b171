"""Logging off the control thread: a :class:`RunLogWriter` behind a writer thread and a
bounded queue, so the 1 kHz loop never waits for the disk.

A hardware run's MCAP writer compresses, writes and (every second) fsyncs; on an SD card one
``fsync`` can stall for tens of milliseconds, longer than the motors' 25 ms watchdog.
:class:`AsyncRunLogWriter` keeps the writer's API (``add_channel`` -> a handle with ``row()`` /
``commit()``, ``write()``, ``next_index()``/``columns``, ``reserve()``/``floats``/
``commit_rows()``; ``log_event``, ``log_transforms``, ``add_metadata``, ``add_attachment``,
``time_ns``, ``latest_log_time_ns``, ``close``) but the control thread only fills
preallocated row blocks:

* every channel owns a fixed pool of blocks (``block_rows`` rows each, enough for
  ``queue_s`` seconds at the channel's rate). The control thread fills the current block
  in place; a full block (or one older than half the flush period) is handed to the writer
  thread through a queue and the next free block is taken from the pool. Nothing is allocated
  per row; the handover is one ``SimpleQueue.put``.
* the writer thread copies each block into the wrapped RunLogWriter with its public API
  (``reserve`` + ``columns`` + ``commit`` per row), returns the block to the pool, and calls
  ``flush()`` (write, close the chunk, fsync when due) every ``flush_every_s`` of wall time.
* **the queue is bounded and never blocks the control loop**: when a channel's pool is empty
  (the writer is stalled on the disk), its rows are written into a scratch block and dropped,
  counted per channel; the writer thread logs one ``/events`` warning per burst of drops
  ("log queue full: N rows of /outer dropped"), and the totals go into the
  ``scitdog.log_queue`` metadata at close. Events (``log_event``) are bounded the same way
  (``max_pending_events``). Control cycles are never dropped, only log rows.
* metadata and attachments are queued in order with everything else (they are written
  outside the loop: before it starts and at close).

Crash safety: rows still queued when the process is killed are lost (normally less than a
flush period, at most ``queue_s``); everything flushed before is salvageable as with the
synchronous writer. :meth:`AsyncRunLogWriter.close` (called by the runner's ``finally``, also
on Ctrl-C and SIGTERM) writes everything queued.

The writer thread lowers itself to ``SCHED_OTHER`` if it inherited ``SCHED_FIFO`` (a run with
``--realtime`` must not have the disk writer compete at real-time priority).

Handles of this writer hand out views of the *current* block: re-read ``columns``/``floats``
after every ``next_index()``/``reserve()`` (do not cache them across commits).
"""
from __future__ import annotations

import math
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import RESULT_LOGGER
from .schema import ChannelSpec, LogFormatError
from .writer import RunLogWriter, store_fields

__all__ = ["AsyncRunLogWriter", "AsyncChannelHandle"]

_STOP = object()
GIL_CHUNK = 32          # rows copied between two releases of the interpreter (writer thread)


class _Block:
    __slots__ = ("arr", "cols", "floats", "views", "times", "n", "handle")

    def __init__(self, handle: AsyncChannelHandle, dtype: np.dtype, rows: int, nfloat: int | None):
        self.handle = handle
        self.arr = np.zeros(rows, dtype=dtype)
        assert dtype.names is not None, "a structured dtype"
        self.cols = {name: self.arr[name] for name in dtype.names}
        self.floats = self.arr.view(np.float64).reshape(rows, nfloat) if nfloat else None
        self.views = [self.arr[i] for i in range(rows)]
        self.times = np.zeros(rows, dtype=np.int64)
        self.n = 0


class AsyncChannelHandle:
    """Control-thread side of one channel (same methods as ``ChannelHandle``)."""

    def __init__(self, owner: AsyncRunLogWriter, inner, spec: ChannelSpec, block_rows: int, n_blocks: int):
        self.spec = spec
        self.inner = inner
        self._owner = owner
        cols = inner.columns
        fields = [(name, col.dtype, col.shape[1:]) for name, col in cols.items()]
        dtype = np.dtype(fields)
        nfloat = None
        if all(col.dtype.kind == "f" and col.dtype.itemsize == 8 for col in cols.values()):
            nfloat = dtype.itemsize // 8
        self.batch_rows = self.block_rows = int(block_rows)
        self.n_blocks = int(n_blocks)
        self._free: deque[_Block] = deque(_Block(self, dtype, block_rows, nfloat) for _ in range(n_blocks))
        self._scratch = _Block(self, dtype, block_rows, nfloat)
        self._cur: _Block | None = self._free.popleft()
        self._t0 = 0
        self._hand_ns = owner._hand_ns
        self._ok = True                   # the row being filled goes to a real block
        self.dropped = 0                  # rows dropped because the pool was empty
        self.committed = 0                # rows accepted
        self.last_ns: int | None = None
        self._arange = np.arange(block_rows, dtype=np.int64)
        self._tmp = np.zeros(block_rows, dtype=np.int64)

    # ---- block management (control thread) -----------------------------------------
    def _target(self, count: int) -> _Block:
        """The block the next ``count`` rows go to (the scratch block when none is free)."""
        cur = self._cur
        if cur is not None and cur.n + count <= self.block_rows:
            self._ok = True
            return cur
        if cur is not None and cur.n:
            self._hand(cur)
        self._cur = cur = self._free.popleft() if self._free else None
        if cur is None:
            self._ok = False
            s = self._scratch
            s.n = 0
            return s
        self._ok = True
        return cur

    def _hand(self, blk: _Block) -> None:
        self._cur = None
        self._owner._put(blk)

    def _committed(self, blk: _Block, count: int, last_ns: int) -> None:
        if not self._ok:
            self.dropped += count
            blk.n = 0
            return
        first = int(blk.times[blk.n])
        if blk.n == 0:
            self._t0 = first
        blk.n += count
        self.committed += count
        self.last_ns = last_ns
        if blk.n >= self.block_rows or last_ns - self._t0 >= self._hand_ns:
            self._hand(blk)

    def hand_over(self) -> None:
        """Hand the partly filled block to the writer thread (flush, close)."""
        cur = self._cur
        if cur is not None and cur.n:
            self._hand(cur)

    # ---- ChannelHandle API -----------------------------------------------------------
    @property
    def pending(self) -> int:
        return self._cur.n if self._cur is not None else 0

    def row(self) -> np.void:
        self._owner._check_open()
        blk = self._target(1)
        return blk.views[blk.n]

    def commit(self, log_time_ns: int) -> None:
        blk = self._cur if self._ok else self._scratch
        if blk is None:                       # commit without row(): treat the row as all zeros
            blk = self._target(1)
        blk.times[blk.n] = log_time_ns
        self._committed(blk, 1, log_time_ns)

    def next_index(self) -> int:
        self._owner._check_open()
        return self._target(1).n

    @property
    def columns(self) -> dict[str, np.ndarray]:
        blk = self._cur if (self._ok and self._cur is not None) else self._scratch
        return blk.cols

    @property
    def floats(self) -> np.ndarray | None:
        blk = self._cur if (self._ok and self._cur is not None) else self._scratch
        return blk.floats

    def reserve(self, count: int) -> int:
        self._owner._check_open()
        if count > self.block_rows:
            raise ValueError(f"{self.spec.topic}: cannot reserve {count} rows of a {self.block_rows}-row block")
        return self._target(count).n

    def commit_rows(self, count: int, first_log_time_ns: int, step_ns: int = 0) -> None:
        blk = self._cur if self._ok else self._scratch
        if blk is None or blk.n + count > self.block_rows:
            raise ValueError(f"{self.spec.topic}: commit_rows({count}) without reserve({count}) first")
        n = blk.n
        if count == 1:
            blk.times[n] = first_log_time_ns
        else:
            t = blk.times[n:n + count]
            if step_ns:
                np.multiply(self._arange[:count], step_ns, out=self._tmp[:count])
                np.add(self._tmp[:count], first_log_time_ns, out=t)
            else:
                t[:] = first_log_time_ns
        self._committed(blk, count, first_log_time_ns + (count - 1) * step_ns)

    def write(self, log_time_ns: int, **values: Any) -> None:
        store_fields(self.spec, self.columns, self.next_index(), values)
        self.commit(log_time_ns)

    # ---- writer thread -------------------------------------------------------------------
    def _drain(self, blk: _Block) -> None:
        """Copy a block into the wrapped channel (writer thread), then free it.

        One ``reserve`` + column copies + ``commit_rows_at`` per block; with a RunLogWriter
        without ``commit_rows_at``, rows go over in chunks of ``GIL_CHUNK`` row commits with
        ``time.sleep(0)`` between, so the control thread waking for its next slot gets the
        interpreter within one chunk instead of Python's 5 ms switch interval."""
        n = blk.n
        try:
            inner = self.inner
            commit_at = getattr(inner, "commit_rows_at", None)   # one call per block where available
            step = n if commit_at is not None else GIL_CHUNK
            for a in range(0, n, step):
                m = min(step, n - a)
                i = inner.reserve(m)
                cols = inner.columns
                for name, arr in blk.cols.items():
                    cols[name][i:i + m] = arr[a:a + m]
                if commit_at is not None:
                    commit_at(blk.times[a:a + m].tolist())
                else:
                    for t in blk.times[a:a + m].tolist():
                        inner.commit(t)
                time.sleep(0)
        finally:
            blk.arr[:n] = 0
            blk.n = 0
            self._free.append(blk)


class AsyncRunLogWriter:
    """A RunLogWriter written by a background thread (module docstring).

    :param writer: the wrapped :class:`RunLogWriter`, created with ``flush_every_s=None`` (this
        class decides when to flush; pass ``fsync_every_s`` to it for fsyncs).
    :param flush_every_s: wall-clock period of ``writer.flush()`` in the writer thread.
    :param queue_s: seconds of rows each channel's block pool holds while the disk stalls.
    :param max_pending_events: events/transforms waiting at most; more are dropped (counted).
    """

    def __init__(self, writer: RunLogWriter, *, flush_every_s: float = 0.25, queue_s: float = 2.0,
                 max_pending_events: int = 4096, default_rate_hz: float = 30_000.0):
        if writer.flush_every_s is not None:
            raise LogFormatError("AsyncRunLogWriter needs a RunLogWriter with flush_every_s=None "
                                 "(the writer thread flushes)")
        if not (math.isfinite(flush_every_s) and flush_every_s > 0):
            raise LogFormatError(f"flush_every_s must be positive, got {flush_every_s!r}")
        if not (math.isfinite(queue_s) and queue_s > 0):
            raise LogFormatError(f"queue_s must be positive, got {queue_s!r}")
        self.writer = writer
        self.path = writer.path
        self.t0_epoch_ns = writer.t0_epoch_ns
        self.flush_every_s = float(flush_every_s)
        self.queue_s = float(queue_s)
        self.default_rate_hz = float(default_rate_hz)
        self._hand_ns = int(flush_every_s * 0.5e9)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._max_events = int(max_pending_events)
        self._ev_put = 0                  # written by the control thread only
        self._ev_done = 0                 # written by the writer thread only
        self.dropped_events = 0
        self._handles: list[AsyncChannelHandle] = []
        self._latest_json_ns: int | None = None
        self._lock = threading.Lock()     # add_channel (control thread) vs. the writer thread
        self._closed = False
        self.error: BaseException | None = None
        self.blocks_written = 0           # writer thread only
        self._blocks_put = 0              # control thread only
        self.max_blocks_queued = 0
        self._reported_drops: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="scitdog-log-writer", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, flush_every_s: float = 0.25, fsync_every_s: float | None = None,
             time_base: str = "host", queue_s: float = 2.0, **writer_kw) -> AsyncRunLogWriter:
        """A new MCAP at ``path`` written by a background thread."""
        w = RunLogWriter(path, flush_every_s=None, fsync_every_s=fsync_every_s, time_base=time_base, **writer_kw)
        try:
            return cls(w, flush_every_s=flush_every_s, queue_s=queue_s)
        except BaseException:
            w.close()
            raise

    # ---- time -------------------------------------------------------------------------
    def time_ns(self, t_s: float) -> int:
        return self.writer.time_ns(t_s)

    def tick_ns(self, tick: int, period_ns: int) -> int:
        return self.writer.tick_ns(tick, period_ns)

    def latest_log_time_ns(self) -> int:
        known = [h.last_ns for h in self._handles if h.last_ns is not None]
        if self._latest_json_ns is not None:
            known.append(self._latest_json_ns)
        return max(known) if known else self.t0_epoch_ns

    # ---- channels -----------------------------------------------------------------------
    def add_channel(self, spec: ChannelSpec, *, batch_rows: int | None = None,
                    metadata: Mapping[str, str] | None = None, queue_rows: int | None = None) -> AsyncChannelHandle:
        """Register a channel (synchronously) and return its control-thread handle.

        Block size: ~1/20 s of rows at ``spec.rate_hz`` (8..512); the pool holds ``queue_s``
        seconds (``queue_rows`` rows if given; channels without a rate assume
        ``default_rate_hz``, e.g. raw CAN frames)."""
        self._check_open()
        rate = spec.rate_hz if spec.rate_hz is not None else self.default_rate_hz
        block = int(min(512, max(8, math.ceil(rate / 20.0), batch_rows or 0)))
        rows = queue_rows if queue_rows is not None else math.ceil(rate * self.queue_s)
        n_blocks = max(2, math.ceil(rows / block) + 1)
        with self._lock:
            inner = self.writer.add_channel(spec, batch_rows=max(block, batch_rows or 0, 2 * block),
                                            metadata=metadata)
        h = AsyncChannelHandle(self, inner, spec, block, n_blocks)
        self._handles.append(h)
        return h

    # ---- queued records -------------------------------------------------------------------
    def _put(self, blk: _Block) -> None:
        self._blocks_put += 1
        queued = self._blocks_put - self.blocks_written
        if queued > self.max_blocks_queued:
            self.max_blocks_queued = queued
        self._q.put(blk)

    def _put_event(self, item) -> bool:
        if self._ev_put - self._ev_done >= self._max_events:
            self.dropped_events += 1
            return False
        self._ev_put += 1
        self._q.put(item)
        return True

    def log_event(self, log_time_ns: int, level: int | str, message: str, name: str = "scitdog", *,
                  file: str = "", line: int = 0) -> None:
        self._check_open()
        t = int(log_time_ns)
        if self._put_event(("event", (t, level, message, name), {"file": file, "line": line})):
            if self._latest_json_ns is None or t > self._latest_json_ns:
                self._latest_json_ns = t

    def log_transforms(self, log_time_ns: int, transforms: Sequence) -> None:
        self._check_open()
        self._put_event(("tf", (int(log_time_ns), list(transforms)), {}))

    def message_channel(self, *args, **kw):
        """A channel for whole messages (set-up time, before the loop: called directly)."""
        self._check_open()
        return self.writer.message_channel(*args, **kw)

    def log_bytes(self, channel, log_time_ns: int, data: bytes) -> None:
        self._check_open()
        self._put_event(("bytes", (channel, int(log_time_ns), bytes(data)), {}))

    def log_message(self, topic: str, log_time_ns: int, message: Any) -> None:
        self._check_open()
        self._put_event(("msg", (topic, int(log_time_ns), message), {}))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._check_open()
        self._q.put(("meta", (name, dict(data)), {}))

    def add_attachment(self, name: str, media_type: str, data: bytes, *, log_time_ns: int | None = None) -> None:
        self._check_open()
        t = self.latest_log_time_ns() if log_time_ns is None else int(log_time_ns)
        self._q.put(("attach", (name, media_type, bytes(data)), {"log_time_ns": t}))

    def flush(self) -> None:
        """Hand every partly filled block to the writer thread and ask it to flush (async)."""
        if self._closed:
            return
        for h in self._handles:
            h.hand_over()
        self._q.put(("flush", (), {}))

    # ---- writer thread --------------------------------------------------------------------
    def _lower_priority(self) -> None:
        try:
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass

    def _report_drops(self) -> None:
        w = self.writer
        for h in self._handles:
            seen = self._reported_drops.get(h.spec.topic, 0)
            if h.dropped > seen:
                self._reported_drops[h.spec.topic] = h.dropped
                w.log_event(w.latest_log_time_ns(), "WARNING",
                            f"log queue full: {h.dropped - seen} rows of {h.spec.topic} dropped "
                            f"(writer behind the disk; the control loop kept its deadline)", name=RESULT_LOGGER)

    def _do(self, item) -> None:
        if isinstance(item, _Block):
            try:
                item.handle._drain(item)
            finally:
                self.blocks_written += 1
            return
        kind, args, kw = item
        w = self.writer
        if kind == "event":
            self._ev_done += 1
            w.log_event(*args, **kw)
        elif kind == "tf":
            self._ev_done += 1
            w.log_transforms(*args)
        elif kind == "bytes":
            self._ev_done += 1
            w.log_bytes(*args)
        elif kind == "msg":
            self._ev_done += 1
            w.log_message(*args)
        elif kind == "meta":
            w.add_metadata(*args)
        elif kind == "attach":
            w.add_attachment(*args, **kw)
        elif kind == "flush":
            self._report_drops()
            w.flush()

    def _run(self) -> None:
        self._lower_priority()
        next_flush = time.monotonic() + self.flush_every_s
        while True:
            try:
                item = self._q.get(timeout=max(0.0, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            try:
                with self._lock:
                    if item is not None:
                        self._do(item)
                    if time.monotonic() >= next_flush:
                        self._report_drops()
                        self.writer.flush()
                        next_flush = time.monotonic() + self.flush_every_s
            except BaseException as e:       # keep draining (blocks go back to their pools)
                if self.error is None:
                    self.error = e
                if isinstance(item, _Block) and item.n:
                    item.arr[:item.n] = 0
                    item.n = 0
                    item.handle._free.append(item)

    # ---- close --------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.path}: the log writer is closed")

    @property
    def closed(self) -> bool:
        return self._closed

    def stats(self) -> dict[str, Any]:
        return {"dropped_rows": {h.spec.topic: h.dropped for h in self._handles if h.dropped},
                "dropped_rows_total": sum(h.dropped for h in self._handles),
                "dropped_events": self.dropped_events, "blocks_written": self.blocks_written,
                "max_blocks_queued": self.max_blocks_queued, "queue_s": self.queue_s,
                "pool_rows": {h.spec.topic: h.block_rows * h.n_blocks for h in self._handles}}

    def close(self, timeout_s: float | None = 30.0) -> None:
        """Hand over every block, wait for the writer thread, finish the file. Idempotent.
        Raises the writer thread's first error (after the file is closed)."""
        if self._closed:
            return
        for h in self._handles:
            h.hand_over()
        self._q.put(("meta", ("scitdog.log_queue", {k: str(v) for k, v in self.stats().items()}), {}))
        self._q.put(("flush", (), {}))
        self._closed = True
        self._q.put(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise LogFormatError(f"{self.path}: log writer thread still blocked after {timeout_s} s "
                                 "(disk stalled); the file is left unfinished (scitdog salvage can recover it)")
        try:
            self.writer.close()
        finally:
            if self.error is not None:
                raise LogFormatError(f"{self.path}: log writer thread failed: "
                                     f"{type(self.error).__name__}: {self.error}") from self.error

    def __enter__(self) -> AsyncRunLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_async_log(path: str | Path, **kw) -> AsyncRunLogWriter:
    """Shorthand for :meth:`AsyncRunLogWriter.open`."""
    return AsyncRunLogWriter.open(path, **kw)
