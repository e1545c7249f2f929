"""The live log's channels streamed over the Foxglove SDK's WebSocket server (``run --foxglove``).

:class:`FoxgloveStream` starts the Foxglove SDK's WebSocket server (``foxglove.start_server``,
protocol ``foxglove.sdk.v1`` / ``foxglove.websocket.v1``) and advertises one channel per log
channel: Foxglove's well-known ``/tf`` and ``/scene`` (:mod:`cybercarpet.live.foxglove`) and
the project's own JSON channels (:data:`cybercarpet.live.log.SCHEMAS`), with the same JSON
Schemas as the MCAP file.  Foxglove connects to ``ws://HOST:PORT`` and shows the run live with
the layout shipped for the logs (``docs/logs.md``).

Where the messages come from: :class:`cybercarpet.live.log.LogWriter` hands every message it
writes, already JSON-encoded, to :meth:`FoxgloveStream.publish` -- on the log thread
(:class:`cybercarpet.live.recording.LogThread`), never in the control cycle.  Publishing is a
call into the SDK (Rust), which queues the bytes for each subscribed client and sends them from
its own threads; a channel nobody subscribed to costs one check.  A slow client loses the
oldest messages of its queue (the SDK's ``message_backlog_size``), it never slows the log.

Rate: the project's per-cycle channels (``/platform``, ``/safety``, ...) are streamed at most at
``rate_hz`` (default 50 Hz: every 5th cycle at 250 Hz) -- enough to watch and plot, while each
streamed message costs the server tens of microseconds of CPU beside the loop
(``benchmarks/log_cost.py``); the log keeps every cycle.  ``/tf`` and ``/scene`` (already at
their own rates), ``/events`` and ``/counters`` (rare, and none may be missed) are streamed
in full.

Bind address: loopback (``127.0.0.1``) unless asked otherwise.  The SDK's server does not say
who connects, so a wider bind follows the tracker's rule
(:func:`cybercarpet.live.tracker.base.check_allowed_senders`): a non-loopback address needs
the list of allowed client networks, and the server itself stays on loopback behind a small
relay (:class:`_Relay`) that accepts a TCP connection only from an allowed address.
"""

from __future__ import annotations

import ipaddress
import math
import selectors
import socket
import threading
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["DEFAULT_FOXGLOVE_PORT", "DEFAULT_STREAM_RATE_HZ", "EVERY_MESSAGE", "FoxgloveStream",
           ]

#: Foxglove's usual WebSocket port (the app's default for "Foxglove WebSocket").
DEFAULT_FOXGLOVE_PORT = 8765
#: default cap of the streamed rate of the per-cycle channels, Hz
DEFAULT_STREAM_RATE_HZ = 50.0
#: topics streamed in full, whatever ``rate_hz``
EVERY_MESSAGE = frozenset({"/tf", "/scene", "/events", "/counters"})
_LOOPBACK = "127.0.0.1"


class FoxgloveStream:
    """A Foxglove WebSocket server publishing the live log's channels (module docstring).

    Args:
        channels: topic -> (schema name, JSON Schema bytes) of every channel to advertise.
        port: TCP port, 0: a free one chosen by the OS (:attr:`address` gives it).
        host: bind address (IPv4); not loopback: ``allowed`` is required.
        allowed: IPv4 addresses or networks allowed to connect when ``host`` is not loopback.
        rate_hz: at most this many messages per second of each topic not in
            :data:`EVERY_MESSAGE` (by log time); 0: every message.
        name: the server name shown by Foxglove.

    Raises:
        ValueError: ``host`` not loopback without ``allowed``, a bad entry of ``allowed``.
        OSError: the port cannot be bound.
    """

    def __init__(self, channels: Mapping[str, tuple[str, bytes]], *, port: int = 0,
                 host: str = _LOOPBACK, allowed: Sequence[str] | None = None,
                 rate_hz: float = DEFAULT_STREAM_RATE_HZ,
                 name: str = "cybercarpet run") -> None:
        import foxglove
        from foxglove import Channel, Context, Schema

        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz >= 0):
            raise ValueError(f"rate_hz must be a finite number >= 0 (0: every message), "
                             f"got {rate_hz!r}")
        from cybercarpet.live.tracker.base import check_allowed_clients

        networks = check_allowed_clients(host, allowed)
        #: topic -> least log-time step between two streamed messages, ns
        self._step_ns = {t: round(1e9 / rate_hz) for t in channels
                         if rate_hz > 0 and t not in EVERY_MESSAGE}
        self._next_ns: dict[str, int] = {}
        self._context = Context()
        self._relay: _Relay | None = None
        inner_port = port if networks is None else 0
        try:
            self._server = foxglove.start_server(name=name, host=_LOOPBACK, port=inner_port,
                                                 context=self._context)
        except RuntimeError as exc:  # FoxgloveError: Failed to bind port: ... (os error 98)
            raise OSError(f"cannot bind {_LOOPBACK}:{inner_port}: {exc}") from None
        try:
            if networks is not None:
                self._relay = _Relay(host, port, ("127.0.0.1", self._server.port), networks)
            self._channels: dict[str, Any] = {
                topic: Channel(topic, schema=Schema(name=schema_name, encoding="jsonschema",
                                                    data=schema),
                               message_encoding="json", context=self._context)
                for topic, (schema_name, schema) in channels.items()}
        except BaseException:
            self._server.stop()
            raise
        self.messages = 0  #: messages handed to the server
        self.decimated = 0  #: messages not streamed (above ``rate_hz``)
        self.errors = 0  #: messages the SDK refused (the log goes on)
        self._closed = False

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` where Foxglove connects (the relay's when there is one)."""
        if self._relay is not None:
            return self._relay.address
        return (_LOOPBACK, self._server.port)

    @property
    def url(self) -> str:
        """``ws://HOST:PORT``, what Foxglove's "Open connection" asks for."""
        host, port = self.address
        return f"ws://{host}:{port}"

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Send one JSON-encoded message of ``topic`` to the clients subscribed to it (never
        raises: a refused message is counted in :attr:`errors`)."""
        channel = self._channels.get(topic)
        if channel is None or self._closed:
            return
        step = self._step_ns.get(topic)
        if step is not None:  # on a grid of ``step`` (no drift), skipping what it missed
            due = self._next_ns.get(topic, log_time_ns)
            if log_time_ns < due:
                self.decimated += 1
                return
            # the next grid point, or one step from now after falling behind
            self._next_ns[topic] = due + step if due + step > log_time_ns else log_time_ns + step
        try:
            channel.base.log(data, log_time_ns)
            self.messages += 1
        except Exception:  # noqa: BLE001 - the stream must never fail the log
            self.errors += 1

    def close(self) -> None:
        """Stop the relay and the server, close the channels (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._relay is not None:
            self._relay.close()
        for channel in self._channels.values():
            channel.close()
        self._server.stop()


class _Relay:
    """A TCP relay from ``host:port`` to the loopback server, accepting only ``allowed``
    peers (IPv4 addresses or networks): the SDK's server cannot refuse a client by address.
    One thread, one selector; bytes are passed on unchanged (the WebSocket handshake too)."""

    def __init__(self, host: str, port: int, target: tuple[str, int],
                 allowed: Sequence[str]) -> None:
        self._nets = [ipaddress.IPv4Network(a, strict=False) for a in allowed]
        self._target = target
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind((host, port))
            self._listen.listen(8)
        except BaseException:
            self._listen.close()
            raise
        self._listen.setblocking(False)
        self.address: tuple[str, int] = self._listen.getsockname()[:2]
        self.refused = 0  #: connections refused (peer not allowed)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listen, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="foxglove-relay", daemon=True)
        self._thread.start()

    def _allowed(self, peer: str) -> bool:
        try:
            ip = ipaddress.IPv4Address(peer)
        except ValueError:
            return False
        return any(ip in net for net in self._nets)

    def _run(self) -> None:
        pairs: dict[socket.socket, socket.socket] = {}
        try:
            while not self._stop:
                for key, _ in self._sel.select(0.5):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    if key.data == "wake":
                        return
                    if sock is self._listen:
                        self._accept(pairs)
                        continue
                    try:
                        chunk = sock.recv(65536)
                    except OSError:
                        chunk = b""
                    other = pairs.get(sock)
                    if chunk and other is not None:
                        try:
                            other.setblocking(True)
                            other.sendall(chunk)
                            other.setblocking(False)
                            continue
                        except OSError:
                            pass
                    for s in (sock, other):
                        if s is not None and s in pairs:
                            self._sel.unregister(s)
                            pairs.pop(s)
                            s.close()
        finally:
            for s in pairs:
                s.close()

    def _accept(self, pairs: dict[socket.socket, socket.socket]) -> None:
        try:
            conn, peer = self._listen.accept()
        except OSError:
            return
        if not self._allowed(peer[0]):
            self.refused += 1
            conn.close()
            return
        try:
            upstream = socket.create_connection(self._target, timeout=2.0)
        except OSError:
            conn.close()
            return
        for s in (conn, upstream):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pairs[conn] = upstream
        pairs[upstream] = conn
        self._sel.register(conn, selectors.EVENT_READ, None)
        self._sel.register(upstream, selectors.EVENT_READ, None)

    def close(self) -> None:
        """Stop the thread, close every socket."""
        self._stop = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._thread.join(5.0)
        self._sel.close()
        for s in (self._listen, self._wake_r, self._wake_w):
            s.close()
