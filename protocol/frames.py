"""Frames: the messages one participant sends in one tick, as one bus sample.

A frame is a sequence of records, each ``<topic> <message JSON>\\n``: the topic (e.g.
``/robot/2/cmd``), one space, the compact JSON message (which never holds a raw newline:
JSON escapes control characters), a newline.  A bus sample costs far more than its bytes
(see protocol/README.md, "Why frames"), so each participant sends one frame per tick; the
message bytes inside are untouched, so a recording holds exactly what its publisher encoded.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from flowform_protocol import codec
from flowform_protocol.codec import MessageError
from flowform_protocol.topics import kind_of

Record = tuple[str, bytes]
Checked = tuple[str, bytes, dict[str, Any]]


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
            kind_of(name)
        except (UnicodeDecodeError, ValueError):
            raise MessageError(f"frame: record {number}: unknown topic {topic[:60]!r}") from None
        records.append((name, data))
    return records


def decode_checked(frame: bytes) -> list[Checked]:
    """(topic, bytes, message) of every record, each message checked against its topic's
    schema; MessageError names the first problem."""
    return check(decode(frame))


def check(records: list[Record]) -> list[Checked]:
    """decode_checked of a frame already split into its records (decode)."""
    return [(topic, data, codec.check(kind_of(topic), codec.decode(data))) for topic, data in records]
