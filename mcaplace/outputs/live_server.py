"""A Foxglove WebSocket server (the `foxglove-sdk` package) that publishes channels as a RecordingWriter
writes them: the same topics, schemas and message bytes, so that a layout made for the files works live.

Foxglove's protocol has no authentication: the server listens on 127.0.0.1 unless told otherwise. A
client that connects late (or tried before the server was up, and joined when it was) gets what is
published from then on, the messages marked `latched` (the reference route) once more when it subscribes
to them, and the last HISTORY messages of the `history` topics (the answers, the map's lines, the log), so
that its plots, map and log start from the beginning of the run. The protocol sends a channel's messages
to every client subscribed to it: a viewer already watching when another joins gets the history again (its
plots and map do not change; its log shows those lines twice). Clients that come and go do not disturb the
publisher: each has its own bounded queue in the server, whose oldest messages are dropped for a client
that cannot keep up.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Collection

from google.protobuf.message import Message as ProtoMessage

from mcaplace.errors import McaplaceError
from mcaplace.io.schemas import json_schema, protobuf_schema_data
from mcaplace.io.writer import dumps, serialise

BACKLOG = 256  # messages queued per client before its oldest are dropped (a slow client must not hold memory)
HISTORY = 20_000  # messages of each history topic kept for late clients (about 10 MB of match messages)
REPLAY_BURST = 64  # history messages sent per catch_up (per frame): a burst must not overflow a client's BACKLOG


class LiveServer:
    """`protobuf_channel`, `json_channel`, `raw_channel` and `write` as a RecordingWriter's; `latch(topic,
    log_time, message)` publishes a message now and again to every client that subscribes later."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "mcaplace",
                 history: Collection[str] = ()):
        import foxglove
        from foxglove.websocket import ServerListener

        self._foxglove = foxglove
        self.context = foxglove.Context()
        self._channels: dict[str, object] = {}
        self._latched: dict[str, tuple[int, bytes]] = {}
        # Topics whose last messages late clients get; a schema name stands for every channel of it.
        self._keep = frozenset(history)
        self._history: dict[str, deque] = {}
        self._sent: dict[str, int] = {}  # messages published per history topic
        self._resend: set[str] = set()
        # topic -> [next message to send again, how many the new subscriber missed] (sent a burst at a time)
        self._replay: dict[str, list[int]] = {}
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
                    if channel.topic in server._history:
                        # What was published before this moment it missed; from now on it gets them live.
                        history = server._history[channel.topic]
                        oldest = history[0][0] if history else 0
                        server._replay[channel.topic] = [oldest, server._sent[channel.topic]]

        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                server_listener=Listener(), message_backlog_size=BACKLOG)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for a taken address
            busy = "in use" in str(exc).lower()
            raise McaplaceError(f"{host}:{port}", f"cannot serve the Foxglove WebSocket protocol here ({exc})" + (
                "; another program serves on this port: choose another --port, or --port 0 for a free one"
                if busy else "")) from None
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
            if topic in self._keep or schema_name in self._keep:
                self._history[topic] = deque(maxlen=HISTORY)
                self._sent[topic] = 0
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
        self._log(topic, serialise(message), int(log_time))

    def copy(self, schema, channel, message) -> None:
        """A message of a recording being played, unchanged."""
        self.raw_channel(schema, channel)
        self._log(channel.topic, bytes(message.data), int(message.log_time))

    def _log(self, topic: str, data: bytes, log_time: int) -> None:
        if topic not in self._history:
            self._channels[topic].log(data, log_time=log_time)
            return
        # Counted before it is sent, and sent outside the lock (the server's thread takes it in on_subscribe
        # while holding its own): a client subscribing in between gets this one live and in its history.
        with self._lock:
            self._history[topic].append((self._sent[topic], log_time, data))
            self._sent[topic] += 1
        self._channels[topic].log(data, log_time=log_time)

    def latch(self, topic: str, log_time: int, message) -> None:
        data = serialise(message)
        self._latched[topic] = (int(log_time), data)
        self._channels[topic].log(data, log_time=int(log_time))

    def catch_up(self) -> None:
        """Publish again, for the clients that subscribed since the last call, the latched messages and the
        history (the publisher calls it per frame, on its own thread)."""
        with self._lock:
            topics, self._resend = self._resend, set()
            burst = []
            for topic, cursor in list(self._replay.items()):
                history = self._history[topic]
                start = max(cursor[0], history[0][0] if history else 0)
                end = min(cursor[1], start + REPLAY_BURST - len(burst))
                first = start - (history[0][0] if history else 0)
                burst += [(topic, history[first + k][1], history[first + k][2]) for k in range(max(end - start, 0))]
                cursor[0] = end
                if end >= cursor[1]:
                    del self._replay[topic]
                if len(burst) >= REPLAY_BURST:
                    break
        for topic in topics:
            log_time, data = self._latched[topic]
            self._channels[topic].log(data, log_time=log_time)
        for topic, log_time, data in burst:
            self._channels[topic].log(data, log_time=log_time)

    def close(self) -> None:
        # The server first: closing a channel unadvertises it, and a viewer then wipes its panels (the map
        # went blank when the source ended); a server that stops leaves what the viewer shows.
        self.server.stop()
        for channel in self._channels.values():
            channel.close()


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
