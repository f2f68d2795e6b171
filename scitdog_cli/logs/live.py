"""Live view: serve a run log's channels over the Foxglove WebSocket protocol while it is written.

A :class:`~scitdog_cli.logs.writer.RunLogWriter` creates every channel on its own
``foxglove.Context``; :func:`start_live_server` starts foxglove-sdk's WebSocket server on that
context, so every message that goes into the MCAP file also goes to each connected client that
subscribed to its channel, with the same schema (ros2msg CDR for ``/outer``, ``/truth``,
``/inner``, ``/timing``; the SDK's protobuf schemas for ``/events``, ``/tf``, ``/scene``;
``std_msgs/msg/String`` for ``/robot_description``). The server runs in the SDK's own threads;
channels nobody subscribed to cost nothing extra, so the control loop's timing is unchanged.

In Foxglove: *Open connection* -> *Foxglove WebSocket* -> ``ws://localhost:8765``.
"""
from __future__ import annotations

import foxglove

from ..errors import ScitdogError

DEFAULT_PORT = 8765
#: Outgoing messages buffered per client: the writer hands over a batch per 0.25 s of log time
#: (1 kHz channels: ~250 messages, /inner: ~1250), so the SDK's default of 1024 would drop part
#: of every /inner batch for a client subscribed to everything.
BACKLOG_MESSAGES = 16384


class LiveServer:
    """A running WebSocket server for one log; :meth:`stop` is idempotent."""

    def __init__(self, server: foxglove.WebSocketServer, host: str):
        self._server: foxglove.WebSocketServer | None = server
        self.host = host

    @property
    def port(self) -> int:
        assert self._server is not None, "the live server is stopped"
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None


def start_live_server(writer, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "scitdog") -> LiveServer:
    """Serve ``writer``'s channels on ``ws://host:port`` (``port=0``: any free port)."""
    if not 0 <= int(port) <= 65535:
        raise ScitdogError(f"--port {port}: expected a TCP port 0..65535")
    try:
        server = foxglove.start_server(name=name, host=host, port=int(port), context=writer.context,
                                       message_backlog_size=BACKLOG_MESSAGES)
    except Exception as exc:   # port in use, no permission, ...
        raise ScitdogError(f"--live: cannot serve on {host}:{port}: {exc}") from exc
    return LiveServer(server, host)


__all__ = ["DEFAULT_PORT", "LiveServer", "start_live_server"]
