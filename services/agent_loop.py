"""The receive-step-publish loop shared by the leader and follower services."""

from __future__ import annotations

import json
import time

from flowform_protocol import codec, frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.nodes import FollowerGroupNode, FollowerNode, LeaderNode
from flowform_services.bus import Bus, Inbound, ServiceError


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


def decoded_records(item: Inbound, service: str) -> list[tuple[str, dict]]:
    """The (topic, message) records of a frame, each checked against its schema."""
    try:
        return [(topic, message) for topic, _, message in frames.decode_checked(item.data)]
    except MessageError as exc:
        raise ServiceError(f"{service}: bad message on {item.topic}: {exc}") from None


def decoded_frame(item: Inbound, service: str) -> dict[str, dict]:
    """The messages of a robot's input frame by topic (a topic appears at most once there)."""
    return dict(decoded_records(item, service))


def run_agent(bus: Bus, node: LeaderNode | FollowerNode | FollowerGroupNode, timeout: float,
              first_timeout: float) -> int:
    """Subscribe to the input frames of the node's robot (or group: one frame holding all its
    robots' inputs), declare the service alive, then answer every input frame with the node's
    output frame, until shutdown.

    Until the first tick the wait is ``first_timeout`` (the world may still be waiting for
    slower services to start), then ``timeout`` per frame."""
    bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
    stream = topics.group_stream(node.robots) if isinstance(node, FollowerGroupNode) else str(node.robot)
    bus.subscribe(topics.robot_input(stream))
    bus.declare_alive()
    out_stream = topics.robot_output(stream)
    last_tick = -1
    try:
        while True:
            item = next_message(bus, first_timeout if last_tick < 0 else timeout, last_tick)
            try:
                out = node.on_inputs(decoded_frame(item, bus.service))
            except MessageError as exc:
                raise ServiceError(f"{bus.service}: bad input frame on {item.topic}: {exc}") from None
            bus.publish_frame(out_stream, [(topic, codec.encode(payload)) for topic, payload in out])
            last_tick = out[0][1]["tick"]
    except Stop as stop:
        return 0 if json.loads(stop.args[0]).get("ok", False) else 1
