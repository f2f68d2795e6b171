"""Foxglove well-known messages, built with foxglove-sdk's own schemas (``foxglove.messages``).

The writer logs ``foxglove.Log`` (``/events``), ``foxglove.FrameTransforms`` (``/tf``) and
``foxglove.SceneUpdate`` (``/scene``, force arrows) as protobuf with the schema (a serialised
``FileDescriptorSet``) that the SDK ships, so nothing here copies a schema by hand. Reading them
back uses the descriptor stored *in the file* (:func:`decode`, google.protobuf), so a reader
needs no copy of the schema either. Logs written before this change hold the same messages as
JSON (``jsonschema`` encoding); :func:`decode` reads those too.

Times in messages are ``Timestamp(sec, nsec)`` of Unix-epoch nanoseconds.
"""

from __future__ import annotations

import functools
import json
import struct
import warnings
from collections.abc import Sequence
from enum import IntEnum
from typing import Any

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    from foxglove import messages as fgm

LOG_SCHEMA_NAME = "foxglove.Log"
FRAME_TRANSFORMS_SCHEMA_NAME = "foxglove.FrameTransforms"
SCENE_UPDATE_SCHEMA_NAME = "foxglove.SceneUpdate"
EVENTS_TOPIC = "/events"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"


class LogLevel(IntEnum):
    """``foxglove.LogLevel`` values (the protobuf enum numbers)."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


_SDK_LEVEL = {
    LogLevel.UNKNOWN: fgm.LogLevel.Unknown, LogLevel.DEBUG: fgm.LogLevel.Debug, LogLevel.INFO: fgm.LogLevel.Info,
    LogLevel.WARNING: fgm.LogLevel.Warning, LogLevel.ERROR: fgm.LogLevel.Error, LogLevel.FATAL: fgm.LogLevel.Fatal,
}

#: A transform as passed to the writer: parent frame, child frame, translation (x, y, z),
#: rotation quaternion (x, y, z, w).
Transform = tuple[str, str, Sequence[float], Sequence[float]]


def stamp(log_time_ns: int) -> fgm.Timestamp:
    """``foxglove.Timestamp`` of a non-negative nanosecond time."""
    if log_time_ns < 0:
        raise ValueError(f"time must be >= 0 ns since the epoch, got {log_time_ns}")
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return fgm.Timestamp(sec, nsec)


def level_of(level: int | str | LogLevel) -> LogLevel:
    """A :class:`LogLevel` from an int (0-5) or a name ("info", "WARN", "error", ...)."""
    if isinstance(level, str):
        key = level.strip().upper()
        key = {"WARN": "WARNING", "CRITICAL": "FATAL"}.get(key, key)
        try:
            return LogLevel[key]
        except KeyError:
            raise ValueError(f"unknown log level {level!r}; use one of {[lv.name for lv in LogLevel]}") from None
    return LogLevel(int(level))


def make_log(log_time_ns: int, level: int | str | LogLevel, message: str, name: str = "scitdog",
             file: str = "", line: int = 0) -> fgm.Log:
    """One ``foxglove.Log``."""
    if int(line) < 0:
        raise ValueError(f"line must be >= 0, got {line}")
    return fgm.Log(timestamp=stamp(log_time_ns), level=_SDK_LEVEL[level_of(level)], message=str(message),
                   name=str(name), file=str(file), line=int(line))


def _vec(values: Sequence[float], n: int, what: str) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"{what} needs {n} values, got {len(out)}")
    return out


def make_frame_transforms(log_time_ns: int, transforms: Sequence[Transform]) -> fgm.FrameTransforms:
    """One ``foxglove.FrameTransforms`` (all transforms stamped ``log_time_ns``)."""
    ts = stamp(log_time_ns)
    items = []
    for parent, child, translation, rotation in transforms:
        if len(translation) != 3:
            raise ValueError(f"translation of {child!r} needs 3 values, got {len(translation)}")
        if len(rotation) != 4:
            raise ValueError(f"rotation (x, y, z, w) of {child!r} needs 4 values, got {len(rotation)}")
        x, y, z = translation
        qx, qy, qz, qw = rotation
        items.append(fgm.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                                        translation=fgm.Vector3(x=float(x), y=float(y), z=float(z)),
                                        rotation=fgm.Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw))))
    return fgm.FrameTransforms(transforms=items)


# ------------------------------------------------------------------------------ decoding
@functools.lru_cache(maxsize=16)
def _message_class(schema_name: str, schema_data: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode(schema_name: str, schema_encoding: str, schema_data: bytes, message_encoding: str,
           data: bytes) -> dict[str, Any]:
    """A Foxglove message as a plain dict with the schema's field names (protobuf or JSON).

    Protobuf messages are decoded with the descriptor stored in the file; times come back as
    ``{"sec", "nsec"}``, enum values as their numbers, missing scalar fields as 0 / "".
    """
    if message_encoding == "json":
        return json.loads(data)
    if message_encoding != "protobuf" or schema_encoding != "protobuf":
        raise ValueError(f"{schema_name}: cannot decode {message_encoding!r} messages")
    from google.protobuf.json_format import MessageToDict

    msg = _message_class(schema_name, bytes(schema_data)).FromString(bytes(data))
    out = MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True,
                        use_integers_for_enums=True)
    return _times(out)


def _times(obj: Any) -> Any:
    # MessageToDict renders google.protobuf.Timestamp as an RFC 3339 string; keep sec/nsec
    if isinstance(obj, dict):
        return {k: (_rfc3339_ns(v) if k == "timestamp" and isinstance(v, str) else _times(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_times(v) for v in obj]
    return obj


def _rfc3339_ns(text: str) -> dict[str, int]:
    from google.protobuf.timestamp_pb2 import Timestamp

    ts = Timestamp()
    ts.FromJsonString(text)
    return {"sec": int(ts.seconds), "nsec": int(ts.nanos)}


def time_ns_of(stamp_obj: dict[str, int]) -> int:
    return int(stamp_obj.get("sec", 0)) * 1_000_000_000 + int(stamp_obj.get("nsec", 0))


__all__ = [
    "EVENTS_TOPIC",
    "FRAME_TRANSFORMS_SCHEMA_NAME",
    "LOG_SCHEMA_NAME",
    "LogLevel",
    "SCENE_TOPIC",
    "SCENE_UPDATE_SCHEMA_NAME",
    "TF_TOPIC",
    "Transform",
    "decode",
    "level_of",
    "make_frame_transforms",
    "make_log",
    "stamp",
    "time_ns_of",
]


def ros2_string_cdr(text: str) -> bytes:
    """CDR (little endian) of a ``std_msgs/msg/String``: header, uint32 length incl. NUL, bytes, NUL."""
    b = text.encode("utf-8") + b"\x00"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(b)) + b
