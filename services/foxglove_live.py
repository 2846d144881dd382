"""Live in Foxglove: a run's recording served over the Foxglove WebSocket protocol as it is written.

    flowform run scenarios/paper.yaml --foxglove 8765            # ws://127.0.0.1:8765
    python -m flowform_services.logger ... --foxglove 0.0.0.0:8765

Foxglove or Lichtblick ("Open connection", Foxglove WebSocket) connect to a running
co-simulation and see every channel of its recording (protocol/recording.py): the flowform
messages and the scene in Foxglove's schemas (protocol/scene.py), with the message bytes the
file gets, at sim time.  The server is foxglove-sdk's; it advertises the channels, sends a
subscriber the messages of the channels it subscribed to, and drops messages for a client too
slow to take them, so a client (connecting, leaving, subscribing to nonsense) changes nothing in
the run or its recording.  The messages written once (the map, its points, the leader's plan)
are sent again when a client subscribes and every second of sim time, so that one who joins
mid-run sees the map (the file holds them once).

It listens on 127.0.0.1 unless an address is given.  Under ``--certs`` it serves wss with the
logger's certificate (a client trusts the run's ``ca.crt`` and names the server ``logger``);
since the SDK cannot ask its clients for certificates, it then refuses a non-loopback address:
the viewer port is no way around the bus's access control.
"""

from __future__ import annotations

import ipaddress
import threading
from typing import Any

from flowform_services.bus import ServiceError
from flowform_services.security import Certs, SecurityError

DEFAULT_HOST = "127.0.0.1"
#: Channels written once at the start, sent again on a later subscription and every RESEND_NS.
LATCHED = frozenset({"/scene/map", "/scene/map_points", "/leader/plan"})
RESEND_NS = 1_000_000_000
#: Messages queued for a client before the server drops its oldest (foxglove-sdk's backlog).
BACKLOG = 4096
NOT_INSTALLED = "foxglove-sdk is not installed: pip install 'flowform[foxglove]'"


def parse_address(text: str, flag: str = "--foxglove") -> tuple[str, int]:
    """(host, port) of ``[HOST:]PORT``; ServiceError (one line) naming the flag otherwise."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 1 <= number <= 65535 or (sep and not host):
        raise ServiceError(f"{flag} {text[:60]!r}: expected [HOST:]PORT with a port in 1..65535")
    return host, number


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class FoxgloveLive:
    """A Foxglove WebSocket server mirroring one recording's channels (RecordingWriter's ``live``)."""

    def __init__(self, address: str, name: str, certs: Certs | None = None, identity: str = "logger") -> None:
        host, port = parse_address(address)
        try:
            import foxglove
        except ImportError:
            raise ServiceError(NOT_INSTALLED) from None
        tls: dict[str, bytes] = {}
        if certs is not None:
            if not is_loopback(host):
                raise ServiceError(f"--foxglove {address}: under --certs the Foxglove server listens on loopback only "
                                   "(its clients cannot be authenticated: foxglove-sdk asks them for no certificate)")
            try:
                _, cert, key = certs.require(identity)
                tls = {"tls_cert": cert.read_bytes(), "tls_key": key.read_bytes()}
            except (SecurityError, OSError) as exc:
                raise ServiceError(f"--foxglove: {exc}") from None
        self.foxglove = foxglove
        self.context = foxglove.Context()
        self.latched: dict[int, tuple[Any, bytes, int]] = {}  # channel id -> (channel, its message, log time)
        self.lock = threading.Lock()
        self.name, self.tls, self.server = name, tls, None
        self.host, self.port = host, port
        self.scheme = "wss" if tls else "ws"
        self.channels: list[Any] = []
        self.resent = 0
        _check_free(host, port, address)  # the one-line error now, before any channel exists

    def start(self) -> None:
        """Serve, once every channel exists: a client that connects meanwhile waits, and then
        is told of all of them at once (subscribing to a channel the server is still adding
        gets "Unknown channel ID" from foxglove-sdk)."""
        try:
            self.server = self.foxglove.start_server(name=self.name, host=self.host, port=self.port,
                                                     context=self.context,
                                                     capabilities=[self.foxglove.Capability.Time],
                                                     server_listener=_Listener(self), message_backlog_size=BACKLOG,
                                                     **self.tls)
        except Exception as exc:  # the SDK's own error type (a busy port, a bad address): one line
            raise ServiceError(f"--foxglove {self.host}:{self.port}: cannot serve: "
                               f"{str(exc).splitlines()[0][:160]}") from None
        self.port = self.server.port

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    def channel(self, topic: str, message_encoding: str, schema_name: str, schema_encoding: str,
                schema_data: bytes) -> Any:
        """A channel of the server for one of the recording's channels."""
        schema = self.foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
        channel = self.foxglove.Channel(topic, schema=schema, message_encoding=message_encoding, context=self.context)
        self.channels.append(channel)
        return channel

    def log(self, channel: Any, data: bytes, log_time: int) -> None:
        if channel.topic() in LATCHED:
            with self.lock:
                self.latched[channel.id()] = (channel, data, log_time)
        channel.log(data, log_time=log_time)

    def resend(self, channel_id: int | None = None) -> None:
        """A latched channel's message again (every latched one's if None), for a client that
        subscribed after it was written."""
        with self.lock:
            latched = list(self.latched.values()) if channel_id is None else \
                [self.latched[channel_id]] if channel_id in self.latched else []
        for channel, data, log_time in latched:
            channel.log(data, log_time=log_time)

    def time(self, log_time: int) -> None:
        """The run's sim time, for the clients' clock; the latched messages again every second."""
        if self.server is None:
            return
        self.server.broadcast_time(log_time)
        if log_time - self.resent >= RESEND_NS:
            self.resent = log_time
            self.resend()

    def close(self) -> None:
        """Stop serving (the clients see the server close)."""
        for channel in self.channels:
            channel.close()
        if self.server is not None:
            self.server.stop()


def _check_free(host: str, port: int, address: str) -> None:
    """ServiceError (one line) if ``host:port`` cannot be listened on now."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
    except OSError as exc:
        raise ServiceError(f"--foxglove {address}: cannot serve: {exc.strerror or exc}") from None


class _Listener:
    """foxglove-sdk's ServerListener: a subscription to a latched channel gets its message again."""

    def __init__(self, live: FoxgloveLive) -> None:
        self.live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.live.resend(channel.id)
