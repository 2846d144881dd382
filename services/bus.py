"""What every service shares: the Zenoh session, its keys, and failing with one clear line.

Topology: the world opens its session in ``router`` mode and listens (default
``tcp/127.0.0.1:7447``); every other service opens a ``client`` session connected to it.
Multicast scouting is off; endpoints are explicit and configurable (``--listen``,
``--connect``, or FLOWFORM_LISTEN / FLOWFORM_CONNECT, comma-separated) for multi-host runs.

Lockstep traffic is RELIABLE with BLOCK congestion control.  Publishers are not
``express``: a put then only queues the message and Zenoh's TX thread sends it, batched with
the others of the tick; measured here, that made a tick 20-25 % faster than express puts,
each of which costs a send system call in the publishing thread.  Data travels as frames
(protocol/frames.py), one sample per sender per tick.  Subscriber callbacks only put
``(stream, frame bytes)`` on a queue: the service's own thread does the work (Zenoh's callback
thread must stay free).

Control keys (not recorded), under ``flowform/<run_id>/control/``:
``scenario`` (queryable, world: the normalised scenario as JSON), ``claim`` (queryable, world:
a free follower index), ``logged`` (logger -> world: last tick written), ``shutdown``
(world -> all: the run is over).  Liveliness tokens ``flowform/<run_id>/alive/<service>``
tell everyone who is up, and who died.

With ``--certs DIR`` (FLOWFORM_CERTS) every link is TLS with mutual authentication and the
world's router enforces access control by certificate (services/security.py).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import queue
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from flowform.scenario import Scenario, ScenarioError, scenario_from_dict
from flowform_protocol import codec, frames
from flowform_protocol.topics import key_expr
from flowform_services.args import fail, seconds
from flowform_services.scheduling import apply_priority
from flowform_services.security import Certs, SecurityError, certs_from, check_endpoints

#: Zenoh's encoding of every data sample (a frame: protocol/frames.py).
FRAME_ENCODING = zenoh.Encoding(frames.ZENOH_ENCODING)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_RUN_ID = "default"


class ServiceError(Exception):
    """The service cannot go on; the message names the service, the cause and the tick."""


def control_key(run_id: str, name: str) -> str:
    return key_expr(run_id, f"/control/{name}")


def alive_key(run_id: str, service: str) -> str:
    return key_expr(run_id, f"/alive/{service}")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run-id", default=os.environ.get("FLOWFORM_RUN_ID", DEFAULT_RUN_ID),
                        help="run id: the key prefix flowform/<run_id>/ (env FLOWFORM_RUN_ID)")
    parser.add_argument("--connect", default=os.environ.get("FLOWFORM_CONNECT", DEFAULT_ENDPOINT),
                        help="endpoint(s) of the world, comma-separated (env FLOWFORM_CONNECT)")
    # string defaults go through the type too: a bad environment value is a one-line error
    parser.add_argument("--startup-timeout", type=seconds, default=os.environ.get("FLOWFORM_STARTUP_TIMEOUT", "20"),
                        help="seconds to wait for the peers at start-up")
    parser.add_argument("--tick-timeout", type=seconds, default=os.environ.get("FLOWFORM_TICK_TIMEOUT", "10"),
                        help="seconds without progress before the run is declared stalled")
    parser.add_argument("--certs", metavar="DIR", default=os.environ.get("FLOWFORM_CERTS") or None,
                        help="TLS with mutual authentication and access control, with the certificates of "
                             "`flowform certs DIR` (env FLOWFORM_CERTS); every endpoint is then tls/HOST:PORT")


def world_wait(tick_timeout: float) -> float:
    """How long a service waits for the world's next frame: longer than the world waits for
    a robot, so the world's verdict on a stalled robot (naming it) comes first."""
    return 2.0 * tick_timeout + 2.0


def lease(tick_timeout: float) -> float:
    """The Zenoh link lease, s: a process stopped for that long loses its link, and so its
    liveliness token, which is how a stalled world or logger is named within the tick timeout
    (Zenoh's default is 10 s)."""
    return min(10.0, max(2.0, tick_timeout / 2.0))


def zenoh_config(mode: str, listen: list[str] | None = None, connect: list[str] | None = None,
                 certs: Certs | None = None, identity: str = "", run_id: str = "",
                 lease_s: float = 10.0) -> zenoh.Config:
    """A session's configuration, with link lease ``lease_s``; with ``certs``, TLS as
    participant ``identity`` (and, for the router, the access control of run ``run_id``):
    SecurityError if an endpoint is not tls/."""
    config = zenoh.Config()
    config.insert_json5("transport/link/tx/lease", str(round(lease_s * 1000)))
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    # No shared-memory transport: Zenoh 1.x puts samples over 3 KB in a shared-memory pool that
    # it creates on first use, so the first two exchanges of a run took 15-40 ms (hundreds under
    # load) where the later ones take 1 ms; a tick's frames are at most tens of KB, cheap to copy.
    config.insert_json5("transport/shared_memory/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen or []))
    config.insert_json5("connect/endpoints", json.dumps(connect or []))
    if certs is not None:
        check_endpoints(listen or [], "--listen")
        check_endpoints(connect or [], "--connect")
        certs.apply(config, identity, mode, run_id)
    return config


def split_endpoints(text: str) -> list[str]:
    return [e.strip() for e in text.split(",") if e.strip()]


@dataclass
class Inbound:
    topic: str
    data: bytes


class Bus:
    """One service's session: publishers by topic, an inbox queue, liveliness, control keys."""

    def __init__(self, service: str, run_id: str, session: zenoh.Session) -> None:
        self.service = service
        self.run_id = run_id
        self.session = session
        self.inbox: queue.Queue[Inbound | tuple[str, str]] = queue.Queue()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None

    # -- opening --------------------------------------------------------------------------
    @classmethod
    def open_client(cls, service: str, run_id: str, connect: str, timeout: float, certs: Certs | None = None,
                    identity: str | None = None, lease_s: float = 10.0) -> Bus:
        """Client session to the world's router, retried until ``timeout`` seconds; with
        ``certs``, as participant ``identity`` (default: the service's name)."""
        config = zenoh_config("client", connect=split_endpoints(connect), certs=certs, identity=identity or service,
                              lease_s=lease_s)
        deadline = time.monotonic() + timeout
        while True:
            try:
                return cls(service, run_id, zenoh.open(config))
            except zenoh.ZError as exc:
                if time.monotonic() > deadline:
                    raise ServiceError(f"{service}: cannot reach the world at {connect} within {timeout:g} s "
                                       f"({str(exc).splitlines()[0][:80]})") from None
                time.sleep(0.1)

    @classmethod
    def open_router(cls, service: str, run_id: str, listen: str, certs: Certs | None = None,
                    lease_s: float = 10.0) -> Bus:
        config = zenoh_config("router", listen=split_endpoints(listen), certs=certs, identity=service, run_id=run_id,
                              lease_s=lease_s)
        try:
            return cls(service, run_id, zenoh.open(config))
        except zenoh.ZError as exc:
            raise ServiceError(f"{service}: cannot listen on {listen}: {str(exc).splitlines()[0][:120]}") from None

    # -- data -----------------------------------------------------------------------------
    # Every data sample is a frame: Zenoh's encoding says so (protobuf, with the schema's name).
    def declare_publisher(self, stream: str) -> zenoh.Publisher:
        """The publisher of ``stream``, declared on first use.  Declared before tick 0, the
        router's matching is done before the clock starts: on first use under way it cost a
        100-robot run its first two ticks (30-40 ms each)."""
        pub = self._publishers.get(stream)
        if pub is None:
            pub = self.session.declare_publisher(key_expr(self.run_id, stream), encoding=FRAME_ENCODING,
                                                 congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE, express=False)
            self._publishers[stream] = pub
        return pub

    def publish(self, stream: str, data: bytes) -> None:
        """One sample on ``stream`` (topics.py: a bus key of the run)."""
        (self._publishers.get(stream) or self.declare_publisher(stream)).put(data)

    def publish_frame(self, stream: str, records: list[frames.Record]) -> None:
        """One sample on ``stream`` holding ``records`` (protocol/frames.py)."""
        self.publish(stream, frames.encode(records))

    def subscribe(self, topic_pattern: str) -> None:
        """Queue every sample of ``flowform/<run_id><topic_pattern>`` as (stream, bytes)."""
        prefix = len(key_expr(self.run_id))
        inbox = self.inbox

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put(Inbound(str(sample.key_expr)[prefix:], sample.payload.to_bytes()))

        self._declared.append(self.session.declare_subscriber(key_expr(self.run_id, topic_pattern), on_sample))

    def watch_liveliness(self) -> None:
        """Queue ('alive', service) / ('gone', service) for every service token of the run."""
        prefix = len(alive_key(self.run_id, ""))
        inbox = self.inbox

        def on_token(sample: zenoh.Sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            inbox.put((kind, str(sample.key_expr)[prefix:]))

        self._declared.append(self.session.liveliness().declare_subscriber(
            alive_key(self.run_id, "**"), on_token, history=True))

    def declare_alive(self) -> None:
        """Announce the service: set up, subscribed, and ready for tick 0.

        What the service holds now (modules, the scenario, its plan) lives for the run:
        gc.freeze moves it out of the cyclic collector's reach, so its full passes, every few
        hundred ticks, stay short instead of costing a tick a few milliseconds.  Every kind's
        message check is written out first (codec.prepare): made on first use, they made the
        run's first ticks late."""
        codec.prepare()
        gc.freeze()
        self._token = self.session.liveliness().declare_token(alive_key(self.run_id, self.service))

    def on_control(self, name: str, callback: Callable[[bytes], None]) -> None:
        self._declared.append(self.session.declare_subscriber(
            control_key(self.run_id, name), lambda s: callback(s.payload.to_bytes())))

    def serve(self, name: str, reply: Callable[[str], bytes]) -> None:
        """A queryable on control/<name>; ``reply(parameters)`` gives the payload."""
        key = control_key(self.run_id, name)

        def on_query(query: zenoh.Query) -> None:
            query.reply(key, reply(str(query.parameters)))

        self._declared.append(self.session.declare_queryable(key, on_query))

    def query(self, name: str, timeout: float, parameters: str = "") -> dict[str, Any]:
        """Ask control/<name>, retried until ``timeout``: the answer, a JSON object.  Every
        reply is read: one that is not a JSON object is refused (logged once); two different
        ones are an error, since one is forged and which cannot be told.  ServiceError if
        nobody answers."""
        deadline = time.monotonic() + timeout
        selector = control_key(self.run_id, name) + (f"?{parameters}" if parameters else "")
        refused = ""
        while time.monotonic() < deadline:
            answers: dict[bytes, dict[str, Any]] = {}
            for reply in self.session.get(selector, consolidation=zenoh.ConsolidationMode.NONE,
                                          timeout=min(1.0, max(0.05, deadline - time.monotonic()))):
                if reply.ok is None:
                    continue
                data = reply.ok.payload.to_bytes()
                try:
                    answers[data] = codec.decode(data)
                except codec.MessageError as exc:
                    if not refused:
                        refused = str(exc)
                        print(f"{self.service}: rejected an answer on control/{name}: {refused}"[:300],
                              file=sys.stderr, flush=True)
            if len(answers) > 1:
                raise ServiceError(f"{self.service}: {len(answers)} different answers on control/{name}: all but one "
                                   "are forged (the bus is not authenticated, so which cannot be told)")
            if answers:
                return answers.popitem()[1]
            time.sleep(0.05)
        raise ServiceError(f"{self.service}: no answer from the world on control/{name} within {timeout:g} s "
                           f"(run id '{self.run_id}')" + (f"; refused: {refused[:100]}" if refused else ""))

    def control(self, name: str, payload: dict[str, Any]) -> None:
        self.session.put(control_key(self.run_id, name), codec.encode(payload),
                         congestion_control=zenoh.CongestionControl.BLOCK)

    # -- closing --------------------------------------------------------------------------
    def _drain(self) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                self.inbox.get_nowait()

    def close(self) -> None:
        """Undeclare everything first (a session with live subscribers can hang at close)."""
        for entity in self._declared:
            self._drain()  # undeclaring waits for running callbacks: none may wait on a full inbox
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        self._declared.clear()
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
            self._token = None
        for pub in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()
        self._publishers.clear()
        self.session.close()


def fetch_scenario(bus: Bus, timeout: float) -> dict[str, Any]:
    """The run's normalised scenario, served by the world (one source of truth), validated."""
    return _served_scenario(bus, timeout)[0]


def run_scenario(bus: Bus, timeout: float) -> Scenario:
    """The run's scenario, served by the world; ServiceError if it does not validate."""
    return _served_scenario(bus, timeout)[1]


def _served_scenario(bus: Bus, timeout: float) -> tuple[dict[str, Any], Scenario]:
    answer = bus.query("scenario", timeout)
    try:
        return answer, scenario_from_dict(answer, "world")
    except ScenarioError as exc:
        raise ServiceError(f"{bus.service}: the scenario served on control/scenario does not validate: {exc}") from None


def install_signal_handlers() -> None:
    """SIGTERM behaves like Ctrl-C: the service's finally-blocks close files and sessions."""
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))


def run_client(service: str, args: argparse.Namespace, body: Callable[[Bus], int]) -> int:
    """Open the service's client session, run ``body(bus)``, and turn every way out into an
    exit code with at most one line on stderr; the session is always closed."""
    install_signal_handlers()
    apply_priority(getattr(args, "rt_priority", 0))  # (scheduling.py) before the session: its threads inherit it
    try:
        bus = Bus.open_client(service, args.run_id, args.connect, args.startup_timeout, certs_from(args.certs),
                              lease_s=lease(args.tick_timeout))
    except SecurityError as exc:  # bad input: a certificate missing, an endpoint not tls/
        return fail(f"{service}: {exc}", code=2)
    except ServiceError as exc:
        return fail(str(exc))
    try:
        return body(bus)
    except ServiceError as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        return fail(f"{bus.service}: interrupted")
    finally:
        bus.close()
