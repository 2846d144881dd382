"""Frames: the messages one participant sends in one tick, as one bus sample.

A frame is a protobuf ``flowform.Frame`` (protocol/schemas/flowform.proto): a sequence of
records, each a topic (``/robot/2/cmd``) and a message in that topic's encoding, as it is
recorded: compact JSON for most topics, a packed protobuf message (protocol/packed.py) for
the per-robot kinds' columns topics (``/robot/*/cmd``: several robots' commands at once).  A
bus sample costs far more than its bytes (see protocol/README.md, "Why frames"), so each
participant sends one frame per tick; the world forwards the robots' records untouched, and
the logger records them as received (a kind that came in parts as one packed message).

A follower group's frames and world/log carry the per-robot kinds as packed records: at
n = 100 decoding, checking and encoding a JSON record per robot was most of the bus's CPU.
A packed record is checked as the records it stands for would be (every value against the
kind's schema, every float finite), and decodes to a :class:`columns.Table`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from flowform.limits import MAX_WIRE_NUMBER
from flowform_protocol import codec, packed, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.columns import Table
from flowform_protocol.topics import kind_of

Record = tuple[str, bytes]
#: (topic, message bytes, message): for a packed record the packed message and its Table
Checked = tuple[str, bytes, "dict[str, Any] | Table"]

#: Any robot index: the receiver checks a record's robots against the ones it expects.
_ANY_ROBOT = range(1, 1 << 31)
#: The schema of a frame (protocol/schemas/flowform.proto; the key's samples' encoding on the bus).
SCHEMA = f"{packed.PACKAGE}.Frame"
#: The Zenoh encoding of a frame sample: ``application/protobuf`` with the schema's name.
ZENOH_ENCODING = f"application/protobuf;{SCHEMA}"


def columns_data(table: Table) -> bytes:
    """A table's packed message (a packed record's data); MessageError for a float that is
    not finite."""
    try:
        return packed.encode(table)
    except ValueError as exc:
        raise MessageError(f"{table.kind} columns: {exc}") from None


def columns_record(table: Table, data: bytes | None = None) -> Record:
    """A table as one packed record (``data``: its columns_data, if already made);
    MessageError for a float that is not finite."""
    return topics.spec_columns_topic(table.kind), columns_data(table) if data is None else data


def record(topic: str, payload: dict[str, Any] | Table) -> Record:
    """The record of a message (or of a table: :func:`columns_record`); MessageError for a
    number that is not finite."""
    return columns_record(payload) if isinstance(payload, Table) else (topic, codec.encode(payload))


def header(payload: dict[str, Any] | Table) -> dict[str, Any]:
    """A checked message's fields, or a table's ``run_id`` and ``tick``."""
    return payload.common if isinstance(payload, Table) else payload


def messages_of(checked: Iterable[Checked]) -> list[tuple[str, dict[str, Any]]]:
    """(topic, message) of every message of checked records, a packed record's robot by robot."""
    out: list[tuple[str, dict[str, Any]]] = []
    for topic, _, payload in checked:
        if isinstance(payload, Table):
            out += payload.records()
        else:
            out.append((topic, payload))
    return out


def encode(records: Iterable[Record]) -> bytes:
    """The ``flowform.Frame`` of records (topic, message bytes)."""
    field = packed.length_delimited
    return b"".join(field(1, field(1, topic.encode()) + field(2, data)) for topic, data in records)


def decode(frame: bytes) -> list[Record]:
    """The records of a frame; MessageError names what is wrong with the framing."""
    records = []
    try:
        for number, wire, body in packed.fields(frame):
            if (number, wire) != (1, 2):
                raise MessageError(f"field {number} (wire type {wire}) is not a record")
            topic, data = b"", None
            for inner, inner_wire, value in packed.fields(body):
                if inner_wire != 2 or inner not in (1, 2):
                    raise MessageError(f"a record's field {inner} is not its topic or its data")
                topic, data = (value, data) if inner == 1 else (topic, value)
            records.append((topic, b"" if data is None else data))
    except MessageError as exc:
        raise MessageError(f"frame: not a flowform.Frame: {exc}") from None
    out = []
    for number, (topic, data) in enumerate(records, start=1):
        try:
            name = topic.decode()
            if name not in topics.COLUMNS:
                kind_of(name)
        except (UnicodeDecodeError, ValueError):
            raise MessageError(f"frame: record {number}: unknown topic {topic[:60]!r}") from None
        out.append((name, data))
    return out


def tick_of(record: Record) -> int | None:
    """The tick a record says it is of, unchecked; None if it does not say; MessageError if it
    does not decode."""
    topic, data = record
    if topic in topics.COLUMNS:
        return next((value for number, wire, value in packed.fields(data) if (number, wire) == (2, 0)), None)
    tick = codec.decode(data).get("tick")
    return tick if type(tick) is int else None


def decode_checked(frame: bytes) -> list[Checked]:
    """(topic, bytes, message) of every record, each message checked against its topic's
    schema; MessageError names the first problem."""
    return check(decode(frame))


def check(records: list[Record]) -> list[Checked]:
    """decode_checked of a frame already split into its records (decode).  A frame may not
    hold a robot's message of one kind twice (in two packed records, or in one and as its
    own record); a kind may come in several packed records (a follower group's each)."""
    out: list[Checked] = []
    seen: dict[str, set[int]] = {}  # kind -> the robots of its packed records
    for topic, data in records:
        kind = topics.COLUMNS.get(topic)
        if kind is None:
            out.append((topic, data, codec.check(kind_of(topic), codec.decode(data))))
            continue
        raw = data
        try:
            table = packed.decode_table(raw, kind, _ANY_ROBOT, MAX_WIRE_NUMBER)
        except MessageError as exc:
            raise MessageError(f"{topic}: {exc}") from None
        if not table.robots or not table.common:
            raise MessageError(f"{topic}: no records, or no run_id and tick")
        robots = seen.setdefault(kind, set())
        if not robots.isdisjoint(table.robots):
            raise MessageError(f"{topic}: a robot's message twice in one frame")
        robots.update(table.robots)
        out.append((topic, raw, table))
    if seen:
        for topic, *_ in out:
            if topic not in topics.COLUMNS and topics.robot_of(topic) in seen.get(kind_of(topic), ()):
                raise MessageError(f"{topic} twice in one frame (also in a packed record)")
    return out
