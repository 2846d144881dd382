"""The receive-step-publish loop shared by the leader and follower services."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

from protocol import codec
from protocol.codec import MessageError
from services.bus import Bus, Inbound, ServiceError


class Stop(Exception):  # noqa: N818 - a signal, not an error
    """The world said the run is over."""


def next_message(bus: Bus, timeout: float, last_tick: int) -> Inbound:
    """Next data sample; raises Stop on shutdown, ServiceError if the world dies or stalls."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise ServiceError(f"{bus.service}: nothing from the world for {timeout:g} s after tick {last_tick} "
                               "(stalled)")
        try:
            item = bus.inbox.get(timeout=remaining)
        except Exception:  # queue.Empty
            continue
        if isinstance(item, Inbound):
            return item
        kind, value = item
        if kind == "shutdown":
            raise Stop(value)
        if kind == "gone" and value == "world":
            raise ServiceError(f"{bus.service}: the world disappeared after tick {last_tick}")


def decoded(kind: str, item: Inbound, service: str) -> dict:
    try:
        return codec.check(kind, codec.decode(item.data))
    except MessageError as exc:
        raise ServiceError(f"{service}: bad message on {item.topic}: {exc}") from None


def run_agent(bus: Bus, timeout: float, on_message: Callable[[Inbound], list[tuple[str, dict]]],
              first_timeout: float) -> int:
    """Feed every data sample to ``on_message`` and publish what it returns, until shutdown.

    Until the first tick the wait is ``first_timeout`` (the world may still be waiting for
    slower services to start), then ``timeout`` per message."""
    bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
    last_tick = -1
    try:
        while True:
            item = next_message(bus, first_timeout if last_tick < 0 else timeout, last_tick)
            for topic, payload in on_message(item):
                bus.publish(topic, payload)
                last_tick = payload["tick"]
    except Stop as stop:
        return 0 if json.loads(stop.args[0]).get("ok", False) else 1
