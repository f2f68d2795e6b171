"""Recording a run: the MCAP log's channels, rows, timing, events, metadata and the Foxglove extras.

The run engine (:func:`scitdog_cli.engine.run.run_experiment`) calls one :class:`Recorder` per run:
``open`` (channels laid out as the producers declare their vectors: the controller's
``OUTER_FIELDS``, the backend's ``truth_fields`` and ``inner_fields``; metadata, attachments,
URDF, the live server), ``tick`` (the tick's rows: one slice copy per channel on the fast path),
``timing`` (wall-clock cost of each tick), ``event``, ``finish`` and ``close`` (always, also on
errors and signals: the file is finished).
"""
from __future__ import annotations

import functools
import json
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .. import JOINT_NAMES, LEGS, N_LEGS, __version__
from ..config import to_plain
from ..control.leg_controller import OUTER_FIELDS, OUTER_SIZE
from ..experiments.base import LogView
from ..logs.live import LiveServer, start_live_server
from ..logs.robot_view import RobotView
from ..logs.schema import ChannelSpec, Field
from ..logs.versions import package_versions
from ..logs.writer import RunLogWriter, compression_options
from ..model.kinematics import LegGeometry, LegKinematics, radial_coefficients, radial_of_knee
from ..registry import experiment_type
from .hardware import open_can_log

_UNIT_SUFFIX = re.compile(r"_(A|Nm|N|m|mps|rad|radps|radps2|Npm|Nspm|kgm2)$")
_UNITS = {"A": "A", "Nm": "Nm", "N": "N", "m": "m", "mps": "m/s", "rad": "rad", "radps": "rad/s",
          "radps2": "rad/s^2", "Npm": "N/m", "Nspm": "N s/m", "kgm2": "kg m^2"}


#: Units of signal names that carry none in their suffix (joint angles and rates, time).
_NAME_UNITS = {"q_load": "rad", "dq_load": "rad/s", "q_motor": "rad", "dq_motor": "rad/s", "t_s": "s",
               "t": "s", "contact": "1 (0/1)", "trunk_quat_wxyz": "1 (unit quaternion)"}


def log_field_name(name: str) -> tuple[str, str]:
    """Backend signal name -> (ROS 2 field name, unit): ``tau_out_Nm`` -> (``tau_out``, ``Nm``)."""
    m = _UNIT_SUFFIX.search(name)
    if m:
        return name[: m.start()].lower(), _UNITS[m.group(1)]
    return name.lower(), _NAME_UNITS.get(name.lower(), "")


@functools.lru_cache(maxsize=8)
def git_commit(root: Path) -> str:
    """Short commit of the checkout (``-dirty`` if tracked files changed); once per process."""
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=2)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=2)
        if out.returncode == 0:
            return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except Exception:
        pass
    return "unknown"


def knee_radial_function(geom):
    """``f(q_knee, geom, out)``: ``/truth r_true`` from the knee angles
    (:func:`scitdog_cli.model.kinematics.radial_of_knee`, one compiled call)."""
    return radial_of_knee


def end_events(event, n_done: int, n_ticks: int, dt_s: float) -> None:
    """The events that close a completed run of ``n_done`` of ``n_ticks`` ticks (both recorders)."""
    if n_done < n_ticks:
        event(n_done * dt_s, "INFO", "protocol end: the experiment's protocol is complete")
    event(n_done * dt_s, "INFO", "end of run")


def _open_channels(writer, backend, truth0, ctrl, log_inner):
    ch = {}
    ofields = tuple(Field(n, "float64", c) for n, c, _ in OUTER_FIELDS)
    ch["outer"] = writer.add_channel(ChannelSpec("/outer", "scitdog_msgs/msg/OuterLoop", ofields, 1000.0),
                                     metadata={"units": json.dumps({n: u for n, _, u in OUTER_FIELDS}),
                                               "joint_order": ",".join(JOINT_NAMES),
                                               "description": "1 kHz outer loop: references, errors, gains, every torque term"})
    if not truth0:            # real hardware: no simulator, no ground truth, no firmware internals
        return ch
    tfields, tunits, tmap = [Field("t_s", "float64", 1)], {"t_s": "s"}, []
    for name, arr in truth0.items():
        fname, unit = log_field_name(name)
        tfields.append(Field(fname, "float64", int(np.size(arr))))
        tunits[fname] = unit
        tmap.append((fname, name))
    tfields.append(Field("r_true", "float64", 4))
    tunits["r_true"] = "m"
    ch["truth"] = writer.add_channel(ChannelSpec("/truth", "scitdog_msgs/msg/SimTruth", tuple(tfields), 1000.0),
                                     metadata={"units": json.dumps(tunits),
                                               "description": "simulator ground truth (never seen by the controller)"})
    ch["truth_map"] = tmap
    if log_inner:
        ifields, iunits, imap = [], {}, []
        for name, count in backend.inner_fields:
            fname, unit = log_field_name(name)
            ifields.append(Field(fname, "float64", int(count)))
            iunits[fname] = unit
            imap.append(fname)
        rate = 1.0 / backend.dt_outer_s * backend.n_sub
        ch["inner"] = writer.add_channel(ChannelSpec("/inner", "scitdog_msgs/msg/InnerLoop", tuple(ifields), rate),
                                         metadata={"units": json.dumps(iunits),
                                                   "description": "5 kHz motor firmware loop: currents, filter, saturation, motor/load states"})
        ch["inner_names"] = imap
    # fast path: every channel is all-float64 and laid out as the producers DECLARE their vectors
    # (the controller's OUTER_FIELDS vector, the backend's TRUTH_FIELDS vector and its
    # per-physics-step inner block): whole rows are then one slice copy each

    ovec = getattr(ctrl, "sig_vector", None)
    tvec = getattr(backend, "truth_vector", None)
    declared = [f for f, _ in getattr(backend, "truth_fields", ())]
    o, t = ch["outer"], ch["truth"]
    ok = (ovec is not None and tvec is not None and o.floats is not None and t.floats is not None
          and ovec.shape == (OUTER_SIZE,) and o.floats.shape[1] == OUTER_SIZE
          and [name for _, name in tmap] == declared
          and tvec.shape[0] == sum(n for _, n in backend.truth_fields)
          and t.floats.shape[1] == 1 + tvec.shape[0] + N_LEGS)
    inner = ch.get("inner")
    ibuf = backend.inner_buf if inner is not None else None
    if inner is not None:
        ok = ok and inner.floats is not None and inner.floats.shape[1] == ibuf.shape[1] and inner.batch_rows >= ibuf.shape[0]
    if ok:
        nt = tvec.shape[0]
        geom = LegGeometry.from_robot(backend.robot)
        rk = knee_radial_function(geom)
        ch["fast"] = FastRows(o, ovec, t, tvec, slice(1, 1 + nt), slice(1 + nt, 1 + nt + N_LEGS), rk,
                              backend.truth()["q_load"][2::3], geom, inner, ibuf)
    return ch


@dataclass
class FastRows:
    """The whole-row copy path: channel handles and the vectors their rows are copied from."""

    outer: Any
    ovec: np.ndarray
    truth: Any
    tvec: np.ndarray
    tslice: slice
    rslice: slice
    radial_of_knee: Any
    q_knee: np.ndarray
    geom: Any
    inner: Any
    ibuf: np.ndarray | None


def _write_rows(ch, sig, truth, kin_true, backend, t_ns, sub_ns, t):
    fast = ch.get("fast")
    if fast is not None:
        # whole rows at once: the controller's signal vector, the backend's truth vector and
        # its per-physics-step block, each one slice copy into the channels' record buffers
        f = fast
        outer, ovec, th, tvec, tslice, rslice = f.outer, f.ovec, f.truth, f.tvec, f.tslice, f.rslice
        radial_of_knee, q_knee, geom, inner, ibuf = f.radial_of_knee, f.q_knee, f.geom, f.inner, f.ibuf
        i = outer.reserve(1)
        outer.floats[i] = ovec
        outer.commit_rows(1, t_ns)
        i = th.reserve(1)
        row = th.floats[i]
        row[0] = t
        row[tslice] = tvec
        radial_of_knee(q_knee, geom, row[rslice])
        th.commit_rows(1, t_ns)
        if inner is not None:
            n = ibuf.shape[0]
            i = inner.reserve(n)
            inner.floats[i:i + n] = ibuf
            inner.commit_rows(n, t_ns, sub_ns)
        return
    row = ch["outer"].row()
    for name, v in sig.items():
        row[name] = v if v.shape[0] > 1 else v[0]
    ch["outer"].commit(t_ns)
    if truth is None or "truth" not in ch:
        return
    kin_true.update(truth["q_load"].reshape(N_LEGS, 3), truth["dq_load"].reshape(N_LEGS, 3))
    row = ch["truth"].row()
    row["t_s"] = t
    for fname, name in ch["truth_map"]:
        row[fname] = np.ravel(truth[name])
    row["r_true"] = kin_true.r
    ch["truth"].commit(t_ns)
    inner = ch.get("inner")
    if inner is not None:
        buf = backend.inner_buf
        names = ch["inner_names"]
        for i in range(buf.shape[0]):
            r = inner.row()
            off = 0
            for fname, (_, count) in zip(names, backend.inner_fields, strict=True):
                r[fname] = buf[i, off:off + count] if count > 1 else buf[i, off]
                off += count
            inner.commit(t_ns + i * sub_ns)


def _commit_block(handle, rows: np.ndarray, first_ns: int, step_ns: int) -> None:
    """Rows (n, values) into a channel at ``first_ns + i step_ns``, filling its batch as row by
    row commits would (a batch handed on when full)."""
    n, a = rows.shape[0], 0
    while a < n:
        room = handle.batch_rows - handle.pending
        m = min(n - a, room if room > 0 else handle.batch_rows)
        i = handle.reserve(m)
        handle.floats[i:i + m] = rows[a:a + m]
        handle.commit_rows(m, first_ns + a * step_ns, step_ns)
        a += m


TIMING_BLOCK = 100   # ticks collected before their /timing rows are handed to the log


def _open_timing_channel(writer):
    """Wall-clock loop timing, one message per tick (plottable over time): what the loop cost."""
    fields = (Field("t_s", "float64"), Field("controller_us", "float64"), Field("backend_us", "float64"),
              Field("logging_us", "float64"), Field("period_us", "float64"))
    meta = {"description": "per outer-loop tick, wall clock: controller step, backend apply_action "
                           "(sim: firmware + physics; CAN: send, wait, decode), logging, and the period "
                           "since the previous tick; t_s = sim time of the tick (written in blocks of "
                           f"{TIMING_BLOCK} ticks)",
            "units": json.dumps({"t_s": "s", "controller_us": "us", "backend_us": "us", "logging_us": "us",
                                 "period_us": "us"})}
    return writer.add_channel(ChannelSpec("/timing", "scitdog_msgs/msg/LoopTiming", fields, 1000.0),
                              batch_rows=TIMING_BLOCK, metadata=meta)


def _write_timing(ch, tblock, k0, dt, writer, period_ns, host_time):
    """The last TIMING_BLOCK ticks' timing (tblock rows) as one /timing message each."""
    n = tblock.shape[0]
    i = ch.reserve(n)
    rows = ch.floats[i:i + n]
    rows[:, 0] = (k0 + np.arange(n)) * dt
    rows[:, 1:] = tblock
    if host_time:
        now = time.time_ns()
        ch.commit_rows(n, now - (n - 1) * period_ns, period_ns)
    else:
        ch.commit_rows(n, writer.tick_ns(k0, period_ns), period_ns)


def _open_hardware_channels(writer, backend) -> list[tuple[Any, np.ndarray]]:
    """The CAN backend's per-cycle vectors as channels: ``/motors`` (the motors' telemetry as
    each firmware means it, :mod:`scitdog_cli.backends.can.telemetry`) and ``/imu`` (the IMU's
    reading, age, rate, dropouts); each row is ``t_s`` then the vector, copied in one go."""
    out = []
    specs = []
    tel = getattr(backend, "telemetry", None)
    if tel is not None:
        specs.append(("/motors", "scitdog_msgs/msg/MotorTelemetry", tel.field_specs, tel.vector,
                      "per cycle and motor (joint order), as each firmware means its reply: temperature, "
                      "measured current and torque (peak = 1: bgkatz polled, the largest since the last "
                      "command), error code, bus voltage or voltage headroom, age of the last reply"))
    imu_fields = getattr(backend, "imu_fields", None)
    if imu_fields is not None:
        specs.append(("/imu", "scitdog_msgs/msg/ImuSample", imu_fields, backend.imu_vector,
                      "per cycle: the IMU reading the controller got (body frame), the age of the newest "
                      "sample, the measured rate, dropouts and samples so far"))
    for topic, schema, fields, vec, desc in specs:
        flds = (Field("t_s", "float64"),) + tuple(Field(n, "float64", c) for n, c, _ in fields)
        units = {"t_s": "s", **{n: u for n, _, u in fields}}
        h = writer.add_channel(ChannelSpec(topic, schema, flds, 1000.0),
                               metadata={"units": json.dumps(units), "joint_order": ",".join(JOINT_NAMES),
                                         "description": desc})
        out.append((h, vec))
    return out


CAN_FIELDS = (Field("stamp_ns", "int64"), Field("arbitration_id", "uint32"), Field("bus", "uint8"),
              Field("dlc", "uint8"), Field("flags", "uint8"), Field("data", "uint8", 8))


def _open_can_channels(writer):
    """Raw CAN frames, one message per frame, so any tool can decode the log again."""
    meta = {"description": "raw CAN frames: stamp_ns (host, epoch ns), bus index, 11-bit arbitration id, "
                           "dlc, data[0:dlc]; flags: tx 1 = send failed, rx 1 = error frame",
            "units": json.dumps({"stamp_ns": "ns", "arbitration_id": "1 (CAN id)", "bus": "1 (index)",
                                 "dlc": "bytes", "flags": "1 (0/1)", "data": "1 (bytes)"})}
    tx = writer.add_channel(ChannelSpec("/can/tx", "scitdog_msgs/msg/CanFrame", CAN_FIELDS, None),
                            batch_rows=256, metadata=meta)
    rx = writer.add_channel(ChannelSpec("/can/rx", "scitdog_msgs/msg/CanFrame", CAN_FIELDS, None),
                            batch_rows=256, metadata=meta)
    return {"tx": tx, "tx_failed": tx, "rx": rx, "error": rx}


def write_frames(chans, frames: list) -> None:
    """Append the queued raw CAN frames ``(kind, t_ns, bus, id, data)`` to /can/tx, /can/rx; clears them."""
    for kind, t_ns, bus, aid, data in frames:
        h = chans.get(kind)
        if h is None:
            continue
        r = h.row()
        r["stamp_ns"] = t_ns
        r["arbitration_id"] = aid
        r["bus"] = bus
        r["dlc"] = len(data)
        r["flags"] = 1 if kind in ("tx_failed", "error") else 0
        buf = np.zeros(8, dtype=np.uint8)
        buf[:len(data)] = np.frombuffer(data[:8], dtype=np.uint8)
        r["data"] = buf
        h.commit(int(t_ns))
    frames.clear()


def _write_metadata(writer, project, exp, exp_raw, cname, spec, resolved, chash, seed, backend, variant,
                    world=None, code_version: str | None = None):
    root = project.root
    run_meta = {
        "experiment": exp.name, "experiment_type": exp.type, "controller": cname, "variant": variant,
        "seed": str(seed), "config_hash": chash, "duration_s": repr(resolved["duration_s"]),
        "code_version": code_version or f"scitdog {__version__} ({git_commit(root)})",
        "host": platform.node(), "platform": platform.platform(),
        "joint_order": ",".join(JOINT_NAMES), "legs": ",".join(LEGS),
        "backend": backend.name + ("" if world is backend else
                                   " (simulated MIT boards, MuJoCo plant)" if world is not None else " (hardware)"),
        "outer_rate_hz": repr(1.0 / backend.dt_outer_s),
        "inner_rate_hz": repr(project.robot.inner_loop.rate_hz),
        "time_base": "sim" if world is backend else "host",
    }
    writer.add_metadata("scitdog.run", run_meta)
    writer.add_metadata("scitdog.versions", package_versions())
    writer.add_metadata("scitdog.config", {k: json.dumps(v, default=str) for k, v in resolved.items()})
    try:
        writer.add_metadata("scitdog.contact", {k: str(v) for k, v in world.contact_params().items()})
    except Exception:
        pass
    for rel, doc in (("configs/robot.yaml", project.robot_raw), ("configs/controllers.yaml", project.controllers_raw)):
        # the documents the run was resolved from (robot overrides and overlay applied), not
        # the files on disk now
        writer.add_attachment(rel, "application/yaml", yaml.safe_dump(to_plain(doc), sort_keys=False).encode())
    writer.add_attachment(f"experiments/{exp.name}.yaml", "application/yaml",
                          json.dumps(exp_raw, indent=1).encode())
    try:
        writer.add_attachment("model.xml", "application/xml", world.mjcf_xml.encode())
    except Exception:
        pass




# ------------------------------------------------------------------------------- recorder
class Recorder:
    """What one run writes (see the module docstring). ``enabled=False``: nothing (benchmarks)."""

    def __init__(self, path: Path, *, enabled: bool, flush_every_s: float, tf_rate_hz: float, dt_s: float,
                 n_sub: int, use_can: bool, log_inner: bool, live_port: int | None = None, progress: bool = False):
        self.path, self.enabled, self.use_can = Path(path), bool(enabled), bool(use_can)
        self.flush_every_s, self.dt, self.n_sub, self.log_inner = flush_every_s, float(dt_s), int(n_sub), log_inner
        self.tf_every = max(1, int(round(1.0 / (tf_rate_hz * dt_s))))
        self.period_ns = int(round(dt_s * 1e9))
        self.sub_ns = self.period_ns // max(1, self.n_sub)
        self.live_port, self.progress = live_port, progress
        self.writer: RunLogWriter | None = None
        self.ch = None
        self.can_ch = None
        self.view: RobotView | None = None
        self.live: LiveServer | None = None
        self.timing_ch = None
        self.kin_true: LegKinematics | None = None
        #: (t_s, level, message, logger name) of every event written
        self.events: list[tuple[float, str, str, str]] = []
        self.frames: list = []
        self.tblock = np.zeros((TIMING_BLOCK, 4))   # wall time per tick: controller, backend, logging, period
        self._stage: dict = {}                       # a compiled segment's rows (segment_arrays)

    def frame_logger(self, kind, t_ns, bus, arbitration_id, data) -> None:
        """The CAN backend's raw-frame callback (in the control thread)."""
        self.frames.append((kind, t_ns, bus, arbitration_id, bytes(data)))

    def open_for_hardware(self, has_world: bool) -> None:
        """CAN runs: the log exists before the first frame is sent (preflight included), written by
        a thread so the loop never waits for the disk."""
        if not self.enabled:
            return

        self.writer = open_can_log(self.path, flush_every_s=self.flush_every_s,
                                   fsync_every_s=None if has_world else 1.0)
        self.can_ch = _open_can_channels(self.writer)

    def open(self, *, project, exp, exp_raw, cname, spec, resolved, chash, seed, backend, world, ctrl, variant,
             code_version=None) -> None:
        self.kin_true = LegKinematics(LegGeometry.from_robot(project.robot))
        if not self.enabled:
            return
        if self.writer is None:
            self.writer = RunLogWriter(self.path, flush_every_s=self.flush_every_s, **compression_options())
        w = self.writer
        if self.live_port is not None:             # Foxglove WebSocket: the same channels, live

            self.live = start_live_server(w, self.live_port)
            if self.progress:
                print(f"live: {self.live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr)
        truth0 = world.truth() if world is not None else {}
        self.ch = _open_channels(w, world, truth0, ctrl, self.log_inner and world is not None)
        if self.can_ch is not None:
            self.ch["can"] = self.can_ch
            write_frames(self.can_ch, self.frames)
            self.ch["vectors"] = _open_hardware_channels(w, backend)
        _write_metadata(w, project, exp, exp_raw, cname, spec, resolved, chash, seed, backend, variant, world,
                        code_version=code_version)
        if world is not None:                 # the robot in Foxglove: URDF, /tf, force arrows
            self.view = RobotView(w, project.robot)
            self.view.write_description(w.t0_epoch_ns)
        self.timing_ch = _open_timing_channel(w)

    def event(self, t: float, level: str, msg: str, name: str = "scitdog") -> None:
        """An event at sim time ``t``; ``name`` :data:`scitdog_cli.RESULT_LOGGER` marks one that
        changes what the run's result means."""
        self.events.append((t, level, msg, name))
        if self.writer is not None:
            self.writer.log_event(self.writer.time_ns(t), level, msg, name)

    def tick(self, k: int, t: float, ctrl, world, truth) -> None:
        """The rows of tick ``k``: /outer, /truth (state at t), /inner, CAN frames, /tf."""
        ch = self.ch
        if ch is None:
            return
        t_ns = time.time_ns() if self.use_can else self.writer.t0_epoch_ns + k * self.period_ns
        _write_rows(ch, ctrl.sig, truth, self.kin_true, world, t_ns, self.sub_ns, t)
        for handle, vec in ch.get("vectors", ()):      # /motors, /imu: one slice copy each
            i = handle.reserve(1)
            row = handle.floats[i]
            row[0] = t
            row[1:] = vec
            handle.commit_rows(1, t_ns)
        if self.frames:
            write_frames(ch["can"], self.frames)
        if self.view is not None and k % self.tf_every == 0:
            self.view.log(t_ns, truth)         # /tf of every link, /scene force arrows

    def segment_arrays(self, max_ticks: int) -> dict | None:
        """Staging rows for a compiled run segment (:mod:`scitdog_cli.engine.segment`): the
        kernel writes the rows of its ticks ``k0 ..`` there (row ``k - k0``) as :meth:`tick`'s
        fast path would, and :meth:`segment_rows` hands them to the log. None when the log is
        not written this way (off, CAN, no declared vectors)."""
        ch = self.ch
        if ch is None or self.use_can or self.can_ch is not None or "fast" not in ch or ch.get("vectors"):
            return None
        f = ch["fast"]
        m = int(max_ticks)
        c_r2, c_r0, _ = radial_coefficients(f.geom.l1_m, f.geom.l2_m)
        inner = None if f.inner is None else np.zeros((m * f.ibuf.shape[0], f.ibuf.shape[1]))
        self._stage = {"outer": np.zeros((m, f.ovec.shape[0])), "truth": np.zeros((m, f.truth.floats.shape[1])),
                       "inner": inner, "nt": int(f.tvec.shape[0]), "c_r2": c_r2, "c_r0": c_r0, "staged": True}
        return self._stage

    def segment_begin(self, k0: int, k1: int, world) -> int:
        """Where a compiled segment from tick ``k0`` must end (at most ``k1``): after the next
        tick with a /tf, which :meth:`segment_rows` then logs as :meth:`tick` does."""
        if self.view is None:
            return k1
        e = self.tf_every
        return min(k1, -(-k0 // e) * e + 1)

    def segment_rows(self, k0: int, k_end: int, wall_ns: int, world) -> None:
        """Hand the staged rows of ticks ``k0 .. k_end - 1`` to the log (:meth:`segment_arrays`)
        and their /timing rows: each tick of a segment gets the segment's mean wall time
        (``wall_ns`` in all), counted as backend time. Then the /tf of the last tick if due
        (the truth the segment read at that tick, the contact forces after its step, as
        :meth:`tick` logs them)."""
        n = k_end - k0
        if n <= 0:
            return
        t0 = time.perf_counter_ns()
        assert self.ch is not None and self.writer is not None      # segment_arrays gave the staging
        st, f = self._stage, self.ch["fast"]
        t_ns = self.writer.t0_epoch_ns + k0 * self.period_ns
        _commit_block(f.outer, st["outer"][:n], t_ns, self.period_ns)
        _commit_block(f.truth, st["truth"][:n], t_ns, self.period_ns)
        if f.inner is not None:
            ns = f.ibuf.shape[0]
            if self.sub_ns * ns == self.period_ns:        # the 5 kHz rows evenly spaced: one block
                _commit_block(f.inner, st["inner"][:n * ns], t_ns, self.sub_ns)
            else:
                for i in range(n):
                    _commit_block(f.inner, st["inner"][i * ns:(i + 1) * ns], t_ns + i * self.period_ns, self.sub_ns)
        log_ns = (time.perf_counter_ns() - t0) // n
        per_ns = wall_ns // n
        for k in range(k0, k_end):
            self.timing(k, 0, per_ns, log_ns, per_ns + log_ns)
        k = k_end - 1
        if self.view is not None and k % self.tf_every == 0:
            self.view.log(self.writer.t0_epoch_ns + k * self.period_ns, world.truth_arrays())

    def timing(self, k: int, controller_ns: int, backend_ns: int, logging_ns: int, period_ns: int) -> None:
        j = k % TIMING_BLOCK
        row = self.tblock[j]
        row[0], row[1], row[2], row[3] = controller_ns * 1e-3, backend_ns * 1e-3, logging_ns * 1e-3, period_ns * 1e-3
        if self.timing_ch is not None and j == TIMING_BLOCK - 1:
            _write_timing(self.timing_ch, self.tblock, k + 1 - TIMING_BLOCK, self.dt, self.writer, self.period_ns,
                          self.use_can)

    def finish(self, n_done: int, n_ticks: int) -> None:
        """The end of a completed run: the last partial timing block, end events and metadata."""
        rest = n_done % TIMING_BLOCK        # a run ended between two blocks: its last ticks too
        if self.timing_ch is not None and rest:
            _write_timing(self.timing_ch, self.tblock[:rest], n_done - rest, self.dt, self.writer, self.period_ns,
                          self.use_can)
        end_events(self.event, n_done, n_ticks, self.dt)
        if self.writer is not None:
            self.writer.add_metadata("scitdog.end", {"ticks": str(n_done), "t_end_s": repr(n_done * self.dt)})

    def fatal(self, level: str, msg: str) -> None:
        """An event at the latest log time (the run is ending with an error or a signal)."""
        if self.writer is not None:
            self.writer.log_event(self.writer.latest_log_time_ns(), level, msg)

    def close(self, backend, protocol: dict) -> None:
        """Protocol metadata, the CAN stop sequence's frames and statistics; finish the file."""
        w = self.writer
        if w is not None:
            try:
                if protocol:
                    w.add_metadata("scitdog.protocol", {k: repr(float(v)) for k, v in protocol.items()})
                if self.can_ch is not None:
                    write_frames(self.can_ch, self.frames)      # preflight / the stop sequence's frames
                    w.add_metadata("scitdog.can_stats",
                                   {k: json.dumps(v, default=str) for k, v in backend.stats().items()})
            finally:
                w.close()
        if self.live is not None:
            self.live.stop()


# ------------------------------------------------------------------------- in memory
class MemoryRecorder:
    """A run's signals kept in memory, the arrays the MCAP would hold, for metrics without a file.

    Same interface as :class:`Recorder` (the run engine and the batched engine drive either):
    ``/outer``, ``/truth`` (and ``/inner`` when the run logs it) are preallocated
    ``(rows, values)`` float64 arrays laid out exactly as :func:`_open_channels` lays out the
    log's channels (``np.empty``: the pages of rows never written are never touched, so a run
    the protocol ends early costs only what it wrote); each tick copies its rows in (the
    producers' declared vectors, one slice copy each, as the log's fast path); ``/inner`` only
    if the experiment type's metrics read it (``ExperimentType.metrics_channels``: 5 kHz rows
    are 60 % of a run's signals). :meth:`view`
    gives the :class:`~scitdog_cli.experiments.base.LogView` that
    :func:`scitdog_cli.engine.run.log_view` would build from the finished file: fields as
    ``(rows,)`` / ``(rows, count)`` column views, the resolved config through the same JSON
    round trip as the log's metadata, the protocol numbers. No ``/timing``, ``/tf``, CAN or
    live channels (wall clock and viewer extras, no metric reads them)."""

    def __init__(self, path: Path, *, enabled: bool, flush_every_s: float, tf_rate_hz: float, dt_s: float,
                 n_sub: int, use_can: bool, log_inner: bool, live_port: int | None = None, progress: bool = False):
        if use_can:
            raise ValueError("the in-memory recorder is for simulation runs (CAN runs write their log as they go)")
        self.path, self.enabled, self.dt, self.n_sub, self.log_inner = Path(path), bool(enabled), float(dt_s), \
            int(n_sub), bool(log_inner)
        self.ch: dict[str, Any] | None = None
        self._arr: dict[str, np.ndarray] | None = None
        self.events: list[tuple[float, str, str, str]] = []
        self.frames: list = []
        self.n_rows = 0
        self.n_done: int | None = None          # ticks of a finished run
        self.protocol: dict[str, float] = {}
        self.resolved: dict = {}
        self.error: str | None = None

    def frame_logger(self, kind, t_ns, bus, arbitration_id, data) -> None:     # pragma: no cover (CAN only)
        pass

    def open(self, *, project, exp, exp_raw, cname, spec, resolved, chash, seed, backend, world, ctrl, variant,
             code_version=None) -> None:
        self.resolved = resolved
        if not self.enabled:
            return
        n = int(round(float(resolved["duration_s"]) / backend.dt_outer_s))
        truth0 = world.truth()
        ch: dict[str, Any] = {}
        ofields = [(name, c) for name, c, _ in OUTER_FIELDS]
        tfields = [("t_s", 1)] + [(log_field_name(name)[0], int(np.size(a))) for name, a in truth0.items()] \
            + [("r_true", N_LEGS)]
        # topic -> (fields, rows per tick, array shape); the arrays are made at the first tick
        ch["/outer"] = (ofields, 1, (n, sum(c for _, c in ofields)))
        ch["/truth"] = (tfields, 1, (n, sum(c for _, c in tfields)))

        if self.log_inner and "/inner" in experiment_type(exp.type).metrics_channels:
            ifields = [(log_field_name(name)[0], int(c)) for name, c in backend.inner_fields]
            ch["/inner"] = (ifields, backend.n_sub, (n * backend.n_sub, sum(c for _, c in ifields)))
        self.ch = ch
        self._n = n
        ovec = getattr(ctrl, "sig_vector", None)
        tvec = getattr(world, "truth_vector", None)
        declared = [f for f, _ in getattr(world, "truth_fields", ())]
        self._fast = (ovec is not None and tvec is not None and ovec.shape == (ch["/outer"][2][1],)
                      and list(truth0) == declared and tvec.shape[0] + 1 + N_LEGS == ch["/truth"][2][1])
        self._ovec, self._tvec = ovec, tvec
        self._nt = tvec.shape[0] if tvec is not None else 0
        self._geom = LegGeometry.from_robot(project.robot)
        self._radial_of_knee = knee_radial_function(self._geom)
        self._q_knee = truth0["q_load"][2::3] if self._fast else None
        self._kin = LegKinematics(self._geom)
        self._tmap = [(log_field_name(name)[0], name) for name in truth0]

    def event(self, t: float, level: str, msg: str, name: str = "scitdog") -> None:
        self.events.append((t, level, msg, name))

    def tick(self, k: int, t: float, ctrl, world, truth) -> None:
        """The rows of tick ``k`` (the same values :meth:`Recorder.tick` writes)."""
        a = self._arr
        if a is None:
            if self.ch is None:
                return
            a = self._allocate()
        orow = a["/outer"][k]
        trow = a["/truth"][k]
        if self._fast:
            orow[:] = self._ovec
            nt = self._nt
            trow[0] = t
            trow[1:1 + nt] = self._tvec
            self._radial_of_knee(self._q_knee, self._geom, trow[1 + nt:1 + nt + N_LEGS])
        else:
            ch = self.ch
            assert ch is not None           # the arrays exist: so do the channels
            self._fill(orow, ch["/outer"][0], ctrl.sig)
            self._kin.update(truth["q_load"].reshape(N_LEGS, 3), truth["dq_load"].reshape(N_LEGS, 3))
            vals = {"t_s": t, "r_true": self._kin.r, **{f: truth[name] for f, name in self._tmap}}
            self._fill(trow, ch["/truth"][0], vals)
        inner = a.get("/inner")
        if inner is not None:
            ns = self._n_sub_inner
            inner[k * ns:(k + 1) * ns] = world.inner_buf
        self.n_rows = k + 1

    def segment_begin(self, k0: int, k1: int, world) -> int:
        """Nothing to log before a segment (no /tf in memory)."""
        return k1

    def segment_rows(self, k0: int, k_end: int, wall_ns: int, world) -> None:
        """The rows are in place already (:meth:`segment_arrays`)."""
        self.n_rows = k_end

    def segment_arrays(self, max_ticks: int = 0) -> dict | None:
        """The row arrays a compiled run segment (:mod:`scitdog_cli.engine.segment`) writes
        tick ``k``'s rows into, as :meth:`tick`'s fast path does (``/outer`` = the controller's
        vector, ``/truth`` = time, the truth vector and the true radial coordinates from the
        knee angles, ``/inner`` the period's rows); None when the recorder does not record or
        its producers declare no vectors. Allocated here if the first tick has not come yet."""
        if self.ch is None or not self._fast:
            return None
        a = self._arr if self._arr is not None else self._allocate()
        c_r2, c_r0, _ = radial_coefficients(self._geom.l1_m, self._geom.l2_m)
        return {"outer": a["/outer"], "truth": a["/truth"], "inner": a.get("/inner"), "nt": int(self._nt),
                "c_r2": c_r2, "c_r0": c_r0, "staged": False}

    def _allocate(self) -> dict:
        """The channels' arrays, made at the first tick (``np.empty``: untouched rows cost no
        memory; robots run one after the other then reuse a finished robot's freed memory)."""
        assert self.ch is not None          # open() laid out the channels
        self._arr = {topic: np.empty(shape) for topic, (_, _, shape) in self.ch.items()}
        self._n_sub_inner = self.ch["/inner"][1] if "/inner" in self.ch else 0
        return self._arr

    @staticmethod
    def _fill(row, fields, values) -> None:
        """The slow path (a producer without a declared vector): fields by name, absent ones 0."""
        row[:] = 0.0
        off = 0
        for name, c in fields:
            if name in values:
                row[off:off + c] = np.ravel(values[name])
            off += c

    def timing(self, k: int, controller_ns: int, backend_ns: int, logging_ns: int, period_ns: int) -> None:
        pass

    def finish(self, n_done: int, n_ticks: int) -> None:
        end_events(self.event, n_done, n_ticks, self.dt)
        self.n_done = n_done

    def fatal(self, level: str, msg: str) -> None:
        self.error = msg

    def close(self, backend, protocol: dict) -> None:
        # the log's metadata stores repr(float(v)), read back with float(): the same number
        self.protocol = {k: float(v) for k, v in protocol.items()}

    def view(self) -> LogView:
        """The :class:`LogView` of the rows recorded so far (see the class docstring)."""
        chans: dict[str, dict[str, np.ndarray]] = {}
        arrs = self._arr if self._arr is not None else (self._allocate() if self.ch is not None else {})
        for topic, (fields, per_tick, _) in (self.ch or {}).items():
            a = arrs[topic][: self.n_rows * per_tick]
            out, off = {}, 0
            for name, c in fields:
                out[name] = a[:, off] if c == 1 else a[:, off:off + c]
                off += c
            chans[topic] = out
        cfg = {k: json.loads(json.dumps(v, default=str)) for k, v in self.resolved.items()
               if k in ("experiment", "controller", "robot")}
        events = [{"t_s": t, "level": lv, "message": m, "name": n} for t, lv, m, n in self.events]
        end = {"finished": self.n_done is not None and self.error is None, "salvaged": False,
               "t_end_s": None if self.n_done is None else self.n_done * self.dt,
               "planned_s": self.resolved.get("duration_s")}
        return LogView(chans, cfg.get("experiment", {}), cfg.get("controller"), cfg.get("robot", {}),
                       protocol=dict(self.protocol), events=events, end=end)

    def release(self) -> None:
        """Drop the signal arrays (the batched engine, once the metrics are computed: a finished
        run's memory is returned at once, not when the cycle collector reaches its objects)."""
        self.ch = self._arr = None
        self._ovec = self._tvec = self._q_knee = None

    def nbytes(self) -> int:
        """Bytes of the rows written so far (the channels' touched memory)."""
        if self._arr is None:
            return 0
        assert self.ch is not None          # the arrays exist: so do the channels
        return sum(self._arr[t][: self.n_rows * per_tick].nbytes for t, (_, per_tick, _) in self.ch.items())
