"""A Foxglove WebSocket server (the `foxglove-sdk` package) that publishes channels as a RecordingWriter
writes them: the same topics, schemas and message bytes, so that a layout made for the files works live.

Foxglove's protocol has no authentication: the server listens on 127.0.0.1 unless told otherwise. A
client that connects late gets what is published from then on, and the messages marked `latched` (the
reference route) once more when it subscribes to them. Clients that come and go do not disturb the
publisher: each has its own bounded queue in the server, whose oldest messages are dropped for a client
that cannot keep up.
"""

from __future__ import annotations

import threading

from google.protobuf.message import Message as ProtoMessage

from mcaplace.errors import McaplaceError
from mcaplace.io.schemas import json_schema, protobuf_schema_data
from mcaplace.io.writer import dumps, serialise

BACKLOG = 256  # messages queued per client before its oldest are dropped (a slow client must not hold memory)


class LiveServer:
    """`protobuf_channel`, `json_channel`, `raw_channel` and `write` as a RecordingWriter's; `latch(topic,
    log_time, message)` publishes a message now and again to every client that subscribes later."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "mcaplace"):
        import foxglove
        from foxglove.websocket import ServerListener

        self._foxglove = foxglove
        self.context = foxglove.Context()
        self._channels: dict[str, object] = {}
        self._latched: dict[str, tuple[int, bytes]] = {}
        self._resend: set[str] = set()
        self._lock = threading.Lock()
        self.clients: set[int] = set()
        self.subscriptions = 0
        server = self

        class Listener(ServerListener):
            # Called on the server's own thread: note what to do, the publisher does it.
            def on_subscribe(self, client, channel):
                with server._lock:
                    server.clients.add(client.id)
                    server.subscriptions += 1
                    if channel.topic in server._latched:
                        server._resend.add(channel.topic)

        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                server_listener=Listener(), message_backlog_size=BACKLOG)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for a taken address
            raise McaplaceError(f"{host}:{port}", f"cannot serve the Foxglove WebSocket protocol here ({exc})") from None
        self.host = host

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "::1") else self.host
        return f"ws://{host}:{self.port}"

    # -- channels, as RecordingWriter's ------------------------------------------------------------------
    def _channel(self, topic: str, message_encoding: str, schema_name: str, schema_encoding: str, data: bytes,
                 metadata: dict | None = None) -> str:
        if topic not in self._channels:
            fg = self._foxglove
            schema = fg.Schema(name=schema_name, encoding=schema_encoding, data=data) if schema_name else None
            self._channels[topic] = fg.Channel(topic, schema=schema, message_encoding=message_encoding,
                                               context=self.context,
                                               metadata={str(k): str(v) for k, v in (metadata or {}).items()})
        return topic

    def protobuf_channel(self, topic: str, cls: type[ProtoMessage], metadata: dict | None = None) -> str:
        return self._channel(topic, "protobuf", cls.DESCRIPTOR.full_name, "protobuf", protobuf_schema_data(cls), metadata)

    def json_channel(self, topic: str, schema_name: str, metadata: dict | None = None) -> str:
        return self._channel(topic, "json", schema_name, "jsonschema", dumps(json_schema(schema_name)), metadata)

    def raw_channel(self, schema, channel) -> str:
        """A channel of a recording being played, as it is there (its schema, encoding and metadata)."""
        return self._channel(channel.topic, channel.message_encoding, schema.name if schema else "",
                             schema.encoding if schema else "", schema.data if schema else b"", dict(channel.metadata))

    # -- messages ----------------------------------------------------------------------------------------
    def write(self, topic: str, log_time: int, message) -> None:
        self._channels[topic].log(serialise(message), log_time=int(log_time))

    def copy(self, schema, channel, message) -> None:
        """A message of a recording being played, unchanged."""
        self.raw_channel(schema, channel)
        self._channels[channel.topic].log(bytes(message.data), log_time=int(message.log_time))

    def latch(self, topic: str, log_time: int, message) -> None:
        data = serialise(message)
        self._latched[topic] = (int(log_time), data)
        self._channels[topic].log(data, log_time=int(log_time))

    def resend_latched(self) -> None:
        """Publish again what a client subscribed to since the last call (the publisher calls it per frame)."""
        with self._lock:
            topics, self._resend = self._resend, set()
        for topic in topics:
            log_time, data = self._latched[topic]
            self._channels[topic].log(data, log_time=log_time)

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self.server.stop()


class Tee:
    """Where each item of a live run goes: the WebSocket server (at once) and the recording (an Interleave,
    in log-time order); `stop` is the run's Event (set by Ctrl-C), for the parts that wait."""

    def __init__(self, server: "LiveServer | None", merge, stop):
        self.server, self.merge, self.stop = server, merge, stop
        self.targets = [t for t in (server, merge.out if merge else None) if t is not None]

    def protobuf_channel(self, topic, cls, metadata=None):
        for t in self.targets:
            t.protobuf_channel(topic, cls, metadata)

    def json_channel(self, topic, schema_name, metadata=None):
        for t in self.targets:
            t.json_channel(topic, schema_name, metadata)

    def copy(self, schema, channel, message):
        if self.server:
            self.server.copy(schema, channel, message)
        if self.merge:
            self.merge.copy(schema, channel, message)

    def publish(self, items, latched: bool = False):
        for item in items:
            if self.server:
                (self.server.latch if latched else self.server.write)(*item)
        if self.merge:
            self.merge.add(items)
