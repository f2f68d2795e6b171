"""Foxglove well-known messages written as JSON: ``foxglove.Log`` and ``foxglove.FrameTransforms``.

Foxglove recognises these by schema *name* and decodes JSON messages with a ``jsonschema``
schema; the schema texts below follow the field names and types of the official Foxglove
schemas (optional lineage fields left out). Low rate only (events, 50-100 Hz transforms):
JSON costs ~10 us per message, far too slow for the 5 kHz channels, which use CDR.

Times in messages are ``{"sec": int, "nsec": int}`` of Unix-epoch nanoseconds.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from enum import IntEnum
from typing import Any

LOG_SCHEMA_NAME = "foxglove.Log"
FRAME_TRANSFORMS_SCHEMA_NAME = "foxglove.FrameTransforms"
EVENTS_TOPIC = "/events"
TF_TOPIC = "/tf"


class LogLevel(IntEnum):
    """``foxglove.LogLevel`` values."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}

LOG_JSONSCHEMA: dict[str, Any] = {
    "title": LOG_SCHEMA_NAME,
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of log message"},
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [{"title": lv.name, "const": int(lv)} for lv in LogLevel],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


def _xyz(title: str, keys: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": "number"} for k in keys},
        "required": list(keys),
    }


FRAME_TRANSFORMS_JSONSCHEMA: dict[str, Any] = {
    "title": FRAME_TRANSFORMS_SCHEMA_NAME,
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "title": "foxglove.FrameTransform",
                "type": "object",
                "properties": {
                    "timestamp": {**_TIME, "description": "Timestamp of transform"},
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": _xyz("foxglove.Vector3", "xyz"),
                    "rotation": _xyz("foxglove.Quaternion", "xyzw"),
                },
                "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
            },
        }
    },
    "required": ["transforms"],
}

#: A transform as passed to the writer: parent frame, child frame, translation (x, y, z),
#: rotation quaternion (x, y, z, w).
Transform = tuple[str, str, Sequence[float], Sequence[float]]


def schema_bytes(jsonschema: dict[str, Any]) -> bytes:
    return json.dumps(jsonschema, separators=(",", ":")).encode()


def stamp(log_time_ns: int) -> dict[str, int]:
    """``{"sec", "nsec"}`` of a non-negative nanosecond time."""
    if log_time_ns < 0:
        raise ValueError(f"time must be >= 0 ns since the epoch, got {log_time_ns}")
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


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


def encode_log(
    log_time_ns: int, level: int | str | LogLevel, message: str, name: str = "scitdog",
    file: str = "", line: int = 0,
) -> bytes:
    """JSON bytes of one ``foxglove.Log``."""
    return json.dumps(
        {
            "timestamp": stamp(log_time_ns),
            "level": int(level_of(level)),
            "message": str(message),
            "name": str(name),
            "file": str(file),
            "line": int(line),
        },
        separators=(",", ":"),
    ).encode()


def _vec(values: Sequence[float], n: int, what: str) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"{what} needs {n} values, got {len(out)}")
    return out


def encode_frame_transforms(log_time_ns: int, transforms: Sequence[Transform]) -> bytes:
    """JSON bytes of one ``foxglove.FrameTransforms`` (all transforms stamped ``log_time_ns``)."""
    ts = stamp(log_time_ns)
    items = []
    for parent, child, translation, rotation in transforms:
        x, y, z = _vec(translation, 3, f"translation of {child!r}")
        qx, qy, qz, qw = _vec(rotation, 4, f"rotation (x, y, z, w) of {child!r}")
        items.append(
            {
                "timestamp": ts,
                "parent_frame_id": str(parent),
                "child_frame_id": str(child),
                "translation": {"x": x, "y": y, "z": z},
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            }
        )
    return json.dumps({"transforms": items}, separators=(",", ":")).encode()


def time_ns_of(stamp_obj: dict[str, int]) -> int:
    return int(stamp_obj["sec"]) * 1_000_000_000 + int(stamp_obj["nsec"])


__all__ = [
    "EVENTS_TOPIC",
    "FRAME_TRANSFORMS_JSONSCHEMA",
    "FRAME_TRANSFORMS_SCHEMA_NAME",
    "LOG_JSONSCHEMA",
    "LOG_SCHEMA_NAME",
    "LogLevel",
    "TF_TOPIC",
    "Transform",
    "encode_frame_transforms",
    "encode_log",
    "level_of",
    "schema_bytes",
    "stamp",
    "time_ns_of",
]
