"""The receive-step-publish loop shared by the leader and follower services."""

from __future__ import annotations

import json
import time

from flowform import fpmath
from flowform_protocol import codec, frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.nodes import FollowerGroupNode, FollowerNode, LeaderNode
from flowform_services.bus import Bus, Inbound, ServiceError
from flowform_services.rejects import Rejects, conflict


class Stop(Exception):  # noqa: N818 - a signal, not an error
    """The world said the run is over."""


def next_message(bus: Bus, timeout: float, last_tick: int, rejects: Rejects | None = None) -> Inbound:
    """Next data sample; raises Stop on shutdown, ServiceError if the world dies or stalls.

    A shutdown that is not {"ok": bool, "reason": str, "tick": k} with k no earlier than
    ``last_tick`` cannot be the world's (it sends one, once the run is over) and is refused."""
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
            why = shutdown_problem(value, last_tick)
            if why is None:
                raise Stop(value)
            if rejects is not None:
                rejects.add("/control/shutdown", why, last_tick)
            continue
        if kind == "gone" and value == "world":
            raise ServiceError(f"{bus.service}: the world disappeared after tick {last_tick}")


def shutdown_problem(value: str, last_tick: int) -> str | None:
    """Why a control/shutdown payload cannot be the world's, or None."""
    try:
        message = codec.decode(value)
    except MessageError as exc:
        return str(exc)
    if not (type(message.get("ok")) is bool and isinstance(message.get("reason"), str)
            and type(message.get("tick")) is int):
        return "not {\"ok\": bool, \"reason\": text, \"tick\": integer}"
    if message["tick"] < last_tick:
        return f"the run's tick {message['tick']} is before tick {last_tick}, already here"
    return None


def decoded_records(item: Inbound, service: str) -> list[tuple[str, dict]]:
    """The (topic, message) records of a frame, each checked against its schema (a columns
    record's robot by robot)."""
    try:
        return frames.messages_of(frames.decode_checked(item.data))
    except MessageError as exc:
        raise ServiceError(f"{service}: bad message on {item.topic}: {exc}") from None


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
    out_stream = topics.robot_output(stream)
    bus.declare_publisher(out_stream)
    fpmath.warm()  # its compiled forms loaded before tick 0, not during it
    bus.declare_alive()
    rejects = Rejects(bus.service)
    last_tick, last_frame = -1, b""
    try:
        while True:
            item = next_message(bus, first_timeout if last_tick < 0 else timeout, last_tick, rejects)
            parsed = input_frame_of(item, bus.run_id)
            if isinstance(parsed, str):
                rejects.add(item.topic, parsed, last_tick)
                continue
            tick, messages = parsed
            why = node.refusal(messages) if isinstance(node, FollowerGroupNode) else None
            if why is not None:  # before the ticks: a frame the group cannot take is no conflict
                rejects.add(item.topic, why, last_tick)
                continue
            if tick == last_tick:
                if item.data == last_frame:
                    rejects.add(item.topic, f"a copy of the frame of tick {tick} already taken", last_tick)
                    continue
                raise ServiceError(conflict(bus.service, item.topic, tick))
            if tick != last_tick + 1 and last_tick >= 0:  # the first frame may be of any tick (a late joiner)
                rejects.add(item.topic, f"a frame of tick {tick} after tick {last_tick} (stale or ahead)", last_tick)
                continue
            try:
                out = node.on_inputs(messages)
            except MessageError as exc:
                rejects.add(item.topic, f"not a whole input frame: {exc}", last_tick)
                continue
            try:  # a non-finite output is this service's own fault, named, and never sent
                frame = [frames.record(topic, payload) for topic, payload in out]
            except MessageError as exc:
                raise ServiceError(f"{bus.service}: tick {tick}: {exc}") from None
            bus.publish_frame(out_stream, frame)
            last_tick, last_frame = tick, item.data
    except Stop as stop:
        rejects.report()
        return 0 if json.loads(stop.args[0]).get("ok", False) else 1


def input_frame_of(item: Inbound, run_id: str) -> tuple[int, dict[str, dict]] | str:
    """The tick of an input frame (the latest of its records', all of one run) and its
    messages by topic, or why it is refused (it does not decode, does not match a schema, is
    of another run, holds a topic twice)."""
    try:
        records = frames.decode_checked(item.data)
    except MessageError as exc:
        return str(exc)
    if not records:
        return "an empty frame"
    heads = [frames.header(payload) for _, _, payload in records]
    if any(head["run_id"] != run_id for head in heads):
        return f"a message of another run than '{run_id}'"
    messages = {topic: payload for topic, _, payload in records}
    if len(messages) < len(records):
        return "a topic twice in one frame"
    return max(head["tick"] for head in heads), messages
