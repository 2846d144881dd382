"""Frames: the messages one participant sends in one tick, as one bus sample.

A frame is a sequence of records, each ``<topic> <message JSON>\\n``: the topic (e.g.
``/robot/2/cmd``), one space, the compact JSON message (which never holds a raw newline:
JSON escapes control characters), a newline.  A bus sample costs far more than its bytes
(see protocol/README.md, "Why frames"), so each participant sends one frame per tick; the
world forwards the robots' records untouched, and the logger records them as received (a
kind that came in parts as one columns message).

A **columns record** carries the messages of one per-robot kind of several robots at once:
its topic is the kind's columns channel (``/robot/*/cmd``), its data the columns message
(protocol/columns.py) in base64, so a frame still splits on newlines.  A follower group's
frames and world/log carry the per-robot kinds this way: at n = 100 decoding, checking and
encoding a JSON record per robot was most of the bus's CPU.  A columns record is checked as
the records it stands for would be (every template against the kind's schema, every float
finite), and decodes to a :class:`columns.Table`.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Iterable
from typing import Any

from flowform.limits import MAX_WIRE_NUMBER
from flowform_protocol import codec, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.columns import Shape, Table, decode_table
from flowform_protocol.topics import kind_of

Record = tuple[str, bytes]
#: (topic, message bytes, message): for a columns record the columns message and its Table
Checked = tuple[str, bytes, "dict[str, Any] | Table"]

#: Any robot index: the receiver checks a record's robots against the ones it expects.
_ANY_ROBOT = range(1, 1 << 31)
#: Parsed second lines of the columns records received, per kind (columns.decode's ``shapes``).
_SHAPES: dict[str, dict[tuple[bool, bytes], Shape]] = {kind: {} for kind in topics.COLUMNS.values()}


def columns_data(table: Table) -> bytes:
    """A table's columns message (a columns record's data before base64); MessageError for a
    float that is not finite."""
    try:
        return table.encode()
    except ValueError as exc:
        raise MessageError(f"{table.kind} columns: {exc}") from None


def columns_record(table: Table, data: bytes | None = None) -> Record:
    """A table as one columns record (``data``: its columns_data, if already made);
    MessageError for a float that is not finite."""
    return topics.spec_columns_topic(table.kind), base64.b64encode(columns_data(table) if data is None else data)


def record(topic: str, payload: dict[str, Any] | Table) -> Record:
    """The record of a message (or of a table: :func:`columns_record`); MessageError for a
    number that is not finite."""
    return columns_record(payload) if isinstance(payload, Table) else (topic, codec.encode(payload))


def header(payload: dict[str, Any] | Table) -> dict[str, Any]:
    """A checked message's fields, or a table's ``run_id`` and ``tick``."""
    return payload.common if isinstance(payload, Table) else payload


def messages_of(checked: Iterable[Checked]) -> list[tuple[str, dict[str, Any]]]:
    """(topic, message) of every message of checked records, a columns record's robot by robot."""
    out: list[tuple[str, dict[str, Any]]] = []
    for topic, _, payload in checked:
        if isinstance(payload, Table):
            out += payload.records()
        else:
            out.append((topic, payload))
    return out


def encode(records: Iterable[Record]) -> bytes:
    return b"".join(b"%s %s\n" % (topic.encode(), data) for topic, data in records)


def decode(frame: bytes) -> list[Record]:
    """The records of a frame; MessageError names what is wrong with the framing."""
    if not frame.endswith(b"\n"):
        raise MessageError("frame: does not end with a newline (truncated?)")
    records = []
    for number, line in enumerate(frame[:-1].split(b"\n"), start=1):
        topic, sep, data = line.partition(b" ")
        if not sep:
            raise MessageError(f"frame: record {number} has no '<topic> <json>' form")
        try:
            name = topic.decode()
            if name not in topics.COLUMNS:
                kind_of(name)
        except (UnicodeDecodeError, ValueError):
            raise MessageError(f"frame: record {number}: unknown topic {topic[:60]!r}") from None
        records.append((name, data))
    return records


def tick_of(record: Record) -> int | None:
    """The tick a record says it is of (a columns record's first line), unchecked; None if it
    does not say; MessageError if it does not decode."""
    topic, data = record
    if topic in topics.COLUMNS:
        try:
            data = base64.b64decode(data, validate=True).partition(b"\n")[0]
        except binascii.Error:
            raise MessageError(f"{topic}: not base64") from None
    tick = codec.decode(data).get("tick")
    return tick if type(tick) is int else None


def decode_checked(frame: bytes) -> list[Checked]:
    """(topic, bytes, message) of every record, each message checked against its topic's
    schema; MessageError names the first problem."""
    return check(decode(frame))


def check(records: list[Record]) -> list[Checked]:
    """decode_checked of a frame already split into its records (decode).  A frame may not
    hold a robot's message of one kind twice (in two columns records, or in one and as its
    own record); a kind may come in several columns records (a follower group's each)."""
    out: list[Checked] = []
    seen: dict[str, set[int]] = {}  # kind -> the robots of its columns records
    for topic, data in records:
        kind = topics.COLUMNS.get(topic)
        if kind is None:
            out.append((topic, data, codec.check(kind_of(topic), codec.decode(data))))
            continue
        try:
            raw = base64.b64decode(data, validate=True)
        except binascii.Error:
            raise MessageError(f"{topic}: not base64") from None
        try:
            table = decode_table(raw, kind, _ANY_ROBOT, _SHAPES[kind], MAX_WIRE_NUMBER)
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
                raise MessageError(f"{topic} twice in one frame (also in a columns record)")
    return out
