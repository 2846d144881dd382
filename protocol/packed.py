"""Packed arrays: the messages of one per-robot kind in one tick as one protobuf message.

Every tick each robot sends a command and an estimate and the world measures a pose and a
bearing: at n = 100 about 400 messages a tick.  They travel and are recorded as one protobuf
message per kind and tick (``flowform.Poses``, ``flowform.Bearings``, ``flowform.Commands``,
``flowform.Estimates``, ``flowform.ObstaclePoses``), a packed array per field::

    message Poses {
      string run_id = 1;            // as in every message
      uint64 tick = 2;
      repeated uint32 robot = 3;    // the robots (topic indices), increasing
      repeated double t = 4;        // one per robot: t[r] is robot robot[r]'s
      repeated double x = 5; ...
    }

* a float field has one double per robot; a list of w floats (an estimate's covariance) w per
  robot, robot after robot (``covariance[9 * r + j]``);
* a field that only some messages have (the leader's ``status`` and ``flow_speed``, a
  ``safety`` flag, a re-linked follower's ``leader``, an ``excitation``) has one value per robot
  too, and the robots whose message lacks it hold the field's "none": NaN for a float, ``""``,
  ``0`` or ``false`` otherwise (no message holds any of these: the schemas say so); a field no
  message of the tick has is left out;
* ``tick`` is always written, even 0, so that a reader can tell it from a message without one.

So robot ``robot[r]``'s message is field by field the r-th value; a plot panel addresses it as
``/robot/*/cmd.v[1]``.  Why one message and not one per robot: at n = 1000 an MCAP record costs
about 7 us to write, four kinds a tick 28 us per robot, where the packed arrays cost about 0.3
(protocol/README.md, Recordings).

The schemas are generated here from the message classes (messages.py) and the JSON schemas'
descriptions: :func:`proto_source` gives the ``.proto`` file (``protocol/schemas/flowform.proto``,
kept equal by a test) and :func:`file_descriptor_set` what an MCAP schema record holds.
Encoding and decoding are written here against the wire format (a tag, a length, the bytes:
https://protobuf.dev/programming-guides/encoding/), which lets the packed fields go straight
from and to numpy arrays; readers no one here wrote decode them in the tests.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import sys
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowform_protocol import codec
from flowform_protocol.codec import MessageError
from flowform_protocol.columns import COMMON, Stack, Table
from flowform_protocol.messages import BY_KIND

#: The protobuf package of every flowform message.
PACKAGE = "flowform"
#: The message of each per-robot kind.
MESSAGE_OF = {"pose": "Poses", "bearing": "Bearings", "cmd": "Commands", "estimate": "Estimates",
              "obstacle_pose": "ObstaclePoses"}
#: What MCAP calls this encoding (its well-known "protobuf": schema a FileDescriptorSet).
ENCODING = "protobuf"
#: The .proto file the schemas are given as, inside their FileDescriptorSet.
PROTO_FILE = "flowform.proto"

_VARINT, _FIXED64, _LEN, _FIXED32 = 0, 1, 2, 5


@dataclass(frozen=True)
class Field:
    """One field of a packed message: its protobuf type and number, ``width`` values per robot
    (0: one, for a scalar of the message; w: a list of w floats), ``optional``: some messages
    leave it out (its "none" stands in), ``per_robot``: False for run_id and tick."""

    name: str
    number: int
    proto: str  # double, uint32, uint64, bool, string
    width: int
    optional: bool
    per_robot: bool
    description: str


def _proto_type(annotation: Any) -> tuple[str, bool]:
    """(protobuf type, optional) of a message class's field annotation."""
    text = str(annotation)  # (a string: the classes are declared under `from __future__ import annotations`)
    optional = "None" in text
    base = text.replace("| None", "").replace("None |", "").strip()
    table = {"float": "double", "list[float]": "double", "int": "uint32", "bool": "bool", "str": "string"}
    if base not in table:
        raise TypeError(f"packed: no protobuf type for {text}")
    return table[base], optional


@functools.cache
def fields_of(kind: str) -> tuple[Field, ...]:
    """The fields of ``kind``'s packed message, in number order."""
    schema = json.loads(codec.schema_bytes(kind))
    props = schema["properties"]
    out = [Field("run_id", 1, "string", 0, False, False, props["run_id"].get("description", "")),
           Field("tick", 2, "uint64", 0, False, False, props["tick"].get("description", "")),
           Field("robot", 3, "uint32", 0, False, True, "The robots (their topic indices), increasing: "
                 "every other repeated field holds robot[r]'s value at r.")]
    for f in dataclasses.fields(BY_KIND[kind]):
        if f.name in COMMON or f.name in ("robot", "obstacle"):
            continue
        proto, optional = _proto_type(f.type)
        prop = props[f.name]
        width = prop.get("maxItems", 0) if prop.get("type") == "array" else 0
        if prop.get("type") == "array" and prop.get("minItems") != width:
            raise TypeError(f"packed: {kind}.{f.name} is a list of no fixed length")
        out.append(Field(f.name, len(out) + 1, proto, width, optional, True, prop.get("description", "")))
    return tuple(out)


#: Derived messages of the scene (protocol/scene.py): not sent by any participant, computed from
#: what is recorded.  The same shape as the packed kinds: a value per robot in each field.
ERRORS = "Errors"
ERRORS_FIELDS = (
    Field("run_id", 1, "string", 0, False, False, "Run identifier."),
    Field("tick", 2, "uint64", 0, False, False, "Tick k; sim time t = k * tc."),
    Field("robot", 3, "uint32", 0, False, True, "The followers, increasing: every other field holds robot[r]'s "
          "value at r."),
    Field("leader", 4, "uint32", 0, False, True, "The robot it follows (i - 1, or another after a re-link)."),
    Field("rho", 5, "double", 0, False, True, "True distance to its leader (from the poses), m."),
    Field("phi", 6, "double", 0, False, True, "True bearing of its leader, rad (conventions as the bearing's)."),
    Field("rho_error", 7, "double", 0, False, True, "Estimation error rho_hat - rho, m (the paper's Fig. 6)."),
    Field("phi_error", 8, "double", 0, False, True, "Estimation error wrap(phi_hat - phi), rad (Fig. 5)."),
    Field("distance_error", 9, "double", 0, False, True, "Formation error rho - rho_d, m: rho_d the setpoint of "
          "the scenario or of the last /formation message (which the follower reaches over its transition)."),
    Field("bearing_error", 10, "double", 0, False, True, "Formation error wrap(phi - phi_d), rad (as distance_error)."),
)


def proto_source() -> str:
    """The ``.proto`` file of every packed message and of the bus's frame (protocol/frames.py)."""
    lines = ["// Generated by protocol/packed.py (proto_source); do not edit.", 'syntax = "proto3";', "",
             f"package {PACKAGE};", ""]
    for kind, name in MESSAGE_OF.items():
        lines.append(f"// Every robot's {kind} message of one tick (topic {_topic(kind)}): robot robot[r]'s "
                     "message is the r-th value of each field.")
        lines.append(f"message {name} {{")
        for f in fields_of(kind):
            label = "repeated " if f.per_robot else ""
            lines.append(f"  // {_comment(f)}")
            lines.append(f"  {label}{f.proto} {f.name} = {f.number};")
        lines += ["}", ""]
    lines.append("// Derived by the recording (protocol/scene.py, topic /scene/errors, 10 Hz): each follower's true "
                 "relative state, its estimation and formation errors.")
    lines.append(f"message {ERRORS} {{")
    for f in ERRORS_FIELDS:
        lines += [f"  // {_comment(f)}", f"  {'repeated ' if f.per_robot else ''}{f.proto} {f.name} = {f.number};"]
    lines += ["}", ""]
    lines += ["// One participant's messages of one tick, as one bus sample (protocol/frames.py).",
              "message Frame {", "  repeated Record records = 1;", "}", "",
              "// One message: its topic, and its bytes in the topic's encoding (JSON, or a message above).",
              "message Record {", "  string topic = 1;", "  bytes data = 2;", "}", ""]
    return "\n".join(lines)


def encode_errors(run_id: str, tick: int, columns_: dict[str, np.ndarray]) -> bytes:
    """A flowform.Errors message: ``columns_`` holds robot and leader (ints) and the doubles."""
    parts = [length_delimited(1, run_id.encode()), tag(2, _VARINT), varint(tick)]
    for f in ERRORS_FIELDS[2:]:
        values = np.asarray(columns_[f.name])
        if not len(values):
            continue
        raw = varints(values) if f.proto == "uint32" else values.astype("<f8").tobytes()
        parts.append(length_delimited(f.number, raw))
    return b"".join(parts)


def _topic(kind: str) -> str:
    from flowform_protocol import topics
    return topics.spec_columns_topic(kind)


def _comment(f: Field) -> str:
    text = " ".join(f.description.split())
    if f.width:
        text += f" {f.width} values per robot, robot after robot."
    if f.optional:
        none = {"double": "NaN", "string": '""', "uint32": "0", "bool": "false"}[f.proto]
        text += f" Only some messages have it; {none} for a robot whose message has not."
    return text


@functools.cache
def file_descriptor_set() -> bytes:
    """The serialized FileDescriptorSet of :func:`proto_source` (what an MCAP ``protobuf``
    schema record holds), built field by field from the same :func:`fields_of`."""
    from google.protobuf import descriptor_pb2

    FDP = descriptor_pb2.FieldDescriptorProto
    types_ = {"double": FDP.TYPE_DOUBLE, "uint32": FDP.TYPE_UINT32, "uint64": FDP.TYPE_UINT64,
              "bool": FDP.TYPE_BOOL, "string": FDP.TYPE_STRING, "bytes": FDP.TYPE_BYTES}
    file = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PACKAGE, syntax="proto3")
    for kind, name in MESSAGE_OF.items():
        message = file.message_type.add(name=name)
        for f in fields_of(kind):
            message.field.add(name=f.name, number=f.number, type=types_[f.proto], json_name=_camel(f.name),
                              label=FDP.LABEL_REPEATED if f.per_robot else FDP.LABEL_OPTIONAL)
    message = file.message_type.add(name=ERRORS)
    for f in ERRORS_FIELDS:
        message.field.add(name=f.name, number=f.number, type=types_[f.proto], json_name=_camel(f.name),
                          label=FDP.LABEL_REPEATED if f.per_robot else FDP.LABEL_OPTIONAL)
    frame = file.message_type.add(name="Frame")
    frame.field.add(name="records", number=1, type=FDP.TYPE_MESSAGE, type_name=f".{PACKAGE}.Record",
                    label=FDP.LABEL_REPEATED, json_name="records")
    record = file.message_type.add(name="Record")
    record.field.add(name="topic", number=1, type=FDP.TYPE_STRING, label=FDP.LABEL_OPTIONAL, json_name="topic")
    record.field.add(name="data", number=2, type=FDP.TYPE_BYTES, label=FDP.LABEL_OPTIONAL, json_name="data")
    return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString(deterministic=True)


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(part.title() for part in rest)


def schema_name(kind: str) -> str:
    """The schema name of ``kind``'s packed message (``flowform.Poses``)."""
    return f"{PACKAGE}.{MESSAGE_OF[kind]}"


# -- the wire ----------------------------------------------------------------------------------

def varint(value: int) -> bytes:
    """One unsigned varint."""
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_TAGS: dict[tuple[int, int], bytes] = {}


def tag(number: int, wire: int) -> bytes:
    key = (number, wire)
    got = _TAGS.get(key)
    if got is None:
        got = _TAGS[key] = varint(number << 3 | wire)
    return got


def length_delimited(number: int, data: bytes) -> bytes:
    """A length-delimited field (a string, bytes, a message, a packed array)."""
    return b"".join([tag(number, _LEN), varint(len(data)), data])


def varints(values: np.ndarray) -> bytes:
    """Unsigned values as consecutive varints (a packed array's payload)."""
    v = np.asarray(values, dtype=np.uint64)
    if not len(v) or int(v.max()) < 0x80:
        return v.astype(np.uint8).tobytes()
    groups = ((v[:, None] >> (7 * np.arange(10, dtype=np.uint64))) & np.uint64(0x7F)).astype(np.uint8)
    nonzero = groups != 0
    count = np.where(nonzero.any(axis=1), 10 - nonzero[:, ::-1].argmax(axis=1), 1)  # bytes of each value
    keep = np.arange(10) < count[:, None]
    groups[np.arange(10) < (count - 1)[:, None]] |= 0x80
    return groups[keep].tobytes()


def unvarints(data: bytes | memoryview) -> np.ndarray:
    """Consecutive varints (a packed array) as uint64; MessageError for a cut or overlong one."""
    b = np.frombuffer(data, dtype=np.uint8)
    if not len(b):
        return np.zeros(0, dtype=np.uint64)
    if b[-1] & 0x80:
        raise MessageError("a varint is cut off")
    if int(b.max()) < 0x80:
        return b.astype(np.uint64)
    ends = np.flatnonzero(b < 0x80)
    starts = np.concatenate([[0], ends[:-1] + 1])
    lengths = ends - starts + 1
    if int(lengths.max()) > 10:
        raise MessageError("a varint longer than 10 bytes")
    position = np.arange(len(b)) - np.repeat(starts, lengths)
    values = (b & 0x7F).astype(np.uint64) << (7 * position).astype(np.uint64)
    return np.add.reduceat(values, starts)


def read_varint(data: bytes, at: int) -> tuple[int, int]:
    """(value, next position) of the varint at ``at``; MessageError if cut off."""
    value = shift = 0
    while True:
        if at >= len(data) or shift > 63:
            raise MessageError("a varint is cut off" if at >= len(data) else "a varint longer than 10 bytes")
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, at
        shift += 7


def fields(data: bytes) -> list[tuple[int, int, Any]]:
    """The (number, wire type, value) of every field of a message, in order: an int for a
    varint, bytes for a fixed64, fixed32 or length-delimited field; MessageError for a message
    cut off or of a wire type protobuf does not have (3, 4: groups)."""
    out = []
    at, end = 0, len(data)
    while at < end:
        key, at = read_varint(data, at)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise MessageError("a field number 0")
        if wire == _VARINT:
            value, at = read_varint(data, at)
        elif wire in (_FIXED64, _FIXED32):
            size = 8 if wire == _FIXED64 else 4
            if at + size > end:
                raise MessageError("a fixed-size field is cut off")
            value, at = data[at:at + size], at + size
        elif wire == _LEN:
            size, at = read_varint(data, at)
            if at + size > end:
                raise MessageError("a length-delimited field is cut off")
            value, at = data[at:at + size], at + size
        else:
            raise MessageError(f"field {number} has wire type {wire}, which protobuf 3 does not use")
        out.append((number, wire, value))
    return out


# -- encoding ----------------------------------------------------------------------------------

#: What a robot whose message lacks an optional field holds in its place.
_NONE = {"double": np.nan, "string": "", "uint32": 0, "bool": False}
#: The encoded robot field of the robot lists lately seen, by (first, last, count): a run's
#: rarely change; a hit is compared in full (a list equality, no hashing of it).
_ROBOT_BYTES: dict[tuple[int, int, int], tuple[list[int], bytes]] = {}
#: Whether numpy's doubles are already the wire's (little-endian) bytes.
_LITTLE = sys.byteorder == "little"


@functools.cache
def _encoding_of(kind: str) -> dict[str, tuple[Field, bytes]]:
    """Per field name its Field and its tag as a length-delimited field (the per-robot fields)."""
    return {f.name: (f, tag(f.number, _LEN)) for f in fields_of(kind) if f.per_robot and f.name != "robot"}


def encode(table: Table) -> bytes:
    """The packed message of a table (its records: module docstring).  ValueError for a float
    that is NaN (in a field not optional) or infinite, a field the kind has not, or a value
    that is its field's "none" (``safety: false``, ``status: ""``, ``leader: 0``)."""
    spec = _encoding_of(table.kind)
    robots = table.robots
    m = len(robots)
    parts = []
    common = table.common
    if common:
        if tuple(common) != COMMON:
            raise ValueError(f"packed: common must be {{{', '.join(COMMON)}}}, got {list(common)}")
        parts += [length_delimited(1, common["run_id"].encode()), tag(2, _VARINT), varint(common["tick"])]
    if m:
        key = (robots[0], robots[-1], m)  # a run's lists: checked in full once, then by their ends
        cached = _ROBOT_BYTES.get(key)
        if cached is None or cached[0] != robots:
            if any(b <= a for a, b in itertools.pairwise(robots)) or robots[0] < 0:
                raise ValueError(f"packed: robots must be increasing, got {list(robots[:20])}")
            if len(_ROBOT_BYTES) > 64:
                _ROBOT_BYTES.clear()
            cached = _ROBOT_BYTES[key] = (list(robots), length_delimited(3, varints(np.array(robots))))
        parts.append(cached[1])
    for name, values in table.fields:
        entry = spec.get(name)
        if entry is None:
            raise ValueError(f"packed: {table.kind} has no field '{name}'")
        f, head = entry
        if isinstance(values, dict):
            if values:
                parts.append(_encode_sparse(f, values, m))
            continue
        floats = values if type(values) is np.ndarray and values.dtype == np.float64 else np.asarray(values, float)
        if floats.shape != ((m, f.width) if f.width else (m,)):
            raise ValueError(f"packed: field '{name}' needs {f.width or 1} float(s) per robot")
        if not m:
            continue
        raw = floats.tobytes() if _LITTLE else floats.astype("<f8").tobytes()
        if f.optional:
            finite = np.isfinite(floats)
            if not finite.all():
                nan = np.isnan(floats)
                if nan.all():
                    continue
                if not (finite | nan).all():
                    raise ValueError(f"packed: field '{name}': a float is infinite")
        elif not np.isfinite(floats).all():
            raise ValueError(f"packed: field '{name}': a float is NaN or infinite")
        parts += [head, varint(len(raw)), raw]
    return b"".join(parts)


def _encode_sparse(f: Field, values: dict[int, Any], m: int) -> bytes:
    """A field that is not a float, given on some records (a dict {record: value}), as one value per robot."""
    none = _NONE[f.proto]
    rows = sorted(values)
    if rows[0] < 0 or rows[-1] >= m:
        raise ValueError(f"packed: field '{f.name}' of a record out of range")
    for r in rows:
        value = values[r]
        ok = {"string": str, "uint32": int, "bool": bool}[f.proto]
        if type(value) is not ok or value == none or (f.proto == "uint32" and value < 0):
            raise ValueError(f"packed: field '{f.name}' holds {value!r}, which is not a {f.proto} other than "
                             f"{none!r}")
    if f.proto == "string":
        empty = tag(f.number, _LEN) + b"\x00"
        out, last = [], 0
        for r in rows:
            out.append(empty * (r - last))
            out.append(length_delimited(f.number, values[r].encode()))
            last = r + 1
        out.append(empty * (m - last))
        return b"".join(out)
    column = np.zeros(m, dtype=np.uint64)
    column[rows] = [int(values[r]) for r in rows]
    return length_delimited(f.number, varints(column))


# -- decoding ----------------------------------------------------------------------------------

def _parse(data: bytes, kind: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(run_id and tick if given, {field: its raw values}) of a packed message: doubles and
    varints as arrays, strings as lists; MessageError for a field the message has not, of
    the wrong wire type, or bytes that are not protobuf."""
    by_number = {f.number: f for f in fields_of(kind)}
    common: dict[str, Any] = {}
    chunks: dict[str, list[Any]] = {}
    for number, wire, value in fields(bytes(data)):
        f = by_number.get(number)
        if f is None:
            raise MessageError(f"{schema_name(kind)} has no field {number}")
        if f.proto == "string":
            if wire != _LEN:
                raise MessageError(f"field '{f.name}' is not length-delimited")
            try:
                text = value.decode()
            except UnicodeDecodeError:
                raise MessageError(f"field '{f.name}' is not UTF-8") from None
            if f.per_robot:
                chunks.setdefault(f.name, []).append(text)
            else:
                common[f.name] = text
        elif f.proto == "double":
            if wire == _LEN:
                if len(value) % 8:
                    raise MessageError(f"field '{f.name}': a packed double array of {len(value)} bytes")
                chunks.setdefault(f.name, []).append(value)
            elif wire == _FIXED64:
                chunks.setdefault(f.name, []).append(value)
            else:
                raise MessageError(f"field '{f.name}' is not a double")
        elif not f.per_robot:  # tick
            if wire != _VARINT:
                raise MessageError(f"field '{f.name}' is not a varint")
            common[f.name] = value
        elif wire == _LEN:
            chunks.setdefault(f.name, []).append(unvarints(value))
        elif wire == _VARINT:
            chunks.setdefault(f.name, []).append(np.array([value], dtype=np.uint64))
        else:
            raise MessageError(f"field '{f.name}' is not a varint")
    values: dict[str, Any] = {}
    for name, parts in chunks.items():
        f = next(f for f in fields_of(kind) if f.name == name)
        if f.proto == "double":
            values[name] = np.frombuffer(b"".join(parts), dtype="<f8").astype(float)
        elif f.proto == "string":
            values[name] = parts
        else:
            values[name] = np.concatenate(parts)
    return common, values


@dataclass
class _Skeleton:
    """What a decoded message's bytes say besides its doubles and its tick: a later message of
    the same bytes there (a run's next tick, mostly) is the same table but for those."""

    fixed: np.ndarray          # positions of the bytes that must be equal
    values: np.ndarray         # their bytes
    doubles: list[tuple[str, int, int, int, bool]]  # (field, start, end, width, optional)
    tick: tuple[int, int] | None
    table: Table               # the first message's table (its robots, dict fields, order)


#: Skeletons of the messages lately decoded, by (kind, length); bounded.
_SKELETONS: dict[tuple[str, int], list[_Skeleton]] = {}


def _allowed(robots: list[int], robots_allowed: Collection[int]) -> bool:
    if isinstance(robots_allowed, range) and robots_allowed.step == 1:  # increasing robots: their ends
        return not robots or (robots[0] in robots_allowed and robots[-1] in robots_allowed)
    return all(r in robots_allowed for r in robots)


def _from_skeleton(data: bytes, kind: str, robots_allowed: Collection[int], limit: float | None) -> Table | None:
    """decode_table by a cached skeleton, or None if none fits ``data``."""
    candidates = _SKELETONS.get((kind, len(data)))
    if not candidates:
        return None
    raw = np.frombuffer(data, dtype=np.uint8)
    for sk in candidates:
        if not np.array_equal(raw[sk.fixed], sk.values):
            continue
        table = sk.table
        if not _allowed(table.robots, robots_allowed):
            raise MessageError("'robot' must be increasing indices of this run's robots (or moving obstacles)")
        m = len(table.robots)
        common = dict(table.common)
        if sk.tick is not None:
            start, end = sk.tick
            if raw[end - 1] >= 0x80 or (end - start > 1 and int(raw[start:end - 1].min()) < 0x80):
                continue  # the tick's varint is not one of this length: decode it in full
            common["tick"] = read_varint(data, start)[0]
        arrays = {}
        for name, start, end, width, optional in sk.doubles:
            column = np.frombuffer(data, dtype="<f8", count=(end - start) // 8, offset=start).astype(float)
            finite = np.isfinite(column)
            if not finite.all():
                nan = np.isnan(column)
                if not optional or not (finite | nan).all():
                    raise MessageError(f"field '{name}': a float is {'infinite' if optional else 'NaN or infinite'}")
                if nan.all():
                    return None  # the field is then left out: the full decoding says how
            if limit is not None and (np.abs(column[finite]) > limit).any():
                raise MessageError(f"field '{name}': a float of magnitude above {limit:g}")
            arrays[name] = column.reshape(m, width) if width else column
        fields = [(name, dict(v) if isinstance(v, dict) else arrays[name]) for name, v in table.fields]
        return Table(kind, list(table.robots), common, fields, table.optional)
    return None


def _skeleton_of(data: bytes, kind: str, table: Table) -> _Skeleton | None:
    """The skeleton of a message decoded and checked in full (its ``table``); None if one of
    its double fields comes in parts (an unpacked writer's: not a shape worth one)."""
    by_number = {f.number: f for f in fields_of(kind)}
    free = np.zeros(len(data), dtype=bool)  # the bytes that may differ: the doubles and the tick
    doubles, tick = [], None
    for number, _, start, end in _offsets(bytes(data)):
        f = by_number[number]
        if f.name == "tick":
            tick = (start, end)
            free[start:end] = True
        elif f.proto == "double":
            if any(d[0] == f.name for d in doubles):
                return None
            doubles.append((f.name, start, end, f.width, f.optional))
            free[start:end] = True
    fixed = np.flatnonzero(~free)
    return _Skeleton(fixed, np.frombuffer(bytes(data), dtype=np.uint8)[fixed].copy(), doubles, tick, table)


def _remember(data: bytes, kind: str, table: Table) -> None:
    """The skeleton of a message just decoded and checked in full, for the next ones."""
    skeleton = _skeleton_of(data, kind, table)
    if skeleton is None:
        return
    if len(_SKELETONS) > 256:
        _SKELETONS.clear()
    _SKELETONS.setdefault((kind, len(data)), []).insert(0, skeleton)
    del _SKELETONS[(kind, len(data))][4:]


def decode_table(data: bytes, kind: str, robots_allowed: Collection[int], limit: float | None = None) -> Table:
    """The :class:`Table` of a packed message of ``kind``, checked: every value of the kind's
    type and schema, one per robot (w for a list), the robots increasing and among
    ``robots_allowed``, every float finite (an optional one NaN where left out) and within
    ``limit`` in magnitude if given.  MessageError (one line) for anything else.

    A message whose bytes equal, but for its doubles and its tick, those of one decoded lately
    (a run's next tick) is read by that one's skeleton: only its floats and tick are new, and
    they are checked as above; anything else is decoded and checked in full."""
    table = _from_skeleton(data, kind, robots_allowed, limit)
    if table is not None:
        return table
    table = _decode_in_full(data, kind, robots_allowed, limit)
    if table.common and table.robots:
        _remember(data, kind, table)
    return table


def _decode_in_full(data: bytes, kind: str, robots_allowed: Collection[int], limit: float | None) -> Table:
    common, values = _parse(data, kind)
    if set(common) not in (set(), set(COMMON)):
        raise MessageError("run_id and tick: give both or neither")
    common = {name: common[name] for name in COMMON if name in common}
    robots_raw = values.pop("robot", np.zeros(0, dtype=np.uint64))
    robots = robots_raw.tolist()
    if any(b <= a for a, b in itertools.pairwise(robots)) or not all(r in robots_allowed for r in robots):
        raise MessageError("'robot' must be increasing indices of this run's robots (or moving obstacles)")
    m = len(robots)
    table_fields: list[tuple[str, np.ndarray | dict[int, Any]]] = []
    optional = []
    sparse_rows: set[int] = set()
    for f in fields_of(kind)[3:]:
        raw = values.get(f.name)
        if raw is None:
            if not f.optional and m:
                raise MessageError(f"field '{f.name}' is missing")
            continue
        if len(raw) != m * (f.width or 1):
            raise MessageError(f"field '{f.name}' holds {len(raw)} values for {m} robots")
        if f.proto == "double":
            column = raw.reshape(m, f.width) if f.width else raw
            bad = ~np.isfinite(column) & ~(np.isnan(column) if f.optional else False)
            if bad.any():
                raise MessageError(f"field '{f.name}': a float is {'infinite' if f.optional else 'NaN or infinite'}")
            if limit is not None and (np.abs(column[~np.isnan(column)]) > limit).any():
                raise MessageError(f"field '{f.name}': a float of magnitude above {limit:g}")
            if f.optional:
                if np.isnan(column).all():
                    continue
                optional.append(f.name)
            table_fields.append((f.name, column))
            continue
        none = _NONE[f.proto]
        if f.proto == "string":
            sparse = {r: v for r, v in enumerate(raw) if v != none}
        elif f.proto == "bool":
            if (raw > 1).any():
                raise MessageError(f"field '{f.name}': a bool that is not 0 or 1")
            sparse = {int(r): True for r in np.flatnonzero(raw)}
        else:
            if (raw > 0xFFFFFFFF).any():
                raise MessageError(f"field '{f.name}': a value above uint32")
            sparse = {int(r): int(raw[r]) for r in np.flatnonzero(raw)}
        if not f.optional and len(sparse) < m:
            raise MessageError(f"field '{f.name}' is missing on some robots")
        sparse_rows.update(sparse)
        table_fields.append((f.name, sparse))
    try:
        table = Table(kind, robots, common, table_fields, tuple(optional))
    except ValueError as exc:
        raise MessageError(str(exc)) from None
    if common:  # the rest by the kind's schema, on the records that differ in more than floats
        for r in sorted({0, *sparse_rows}) if m else ():
            codec.check(kind, table.row(r))
        if not m:
            codec.check(kind, {**common, **_zero_record(kind)})
    return table


@functools.cache
def _zero_record(kind: str) -> dict[str, Any]:
    return {f.name: [0.0] * f.width if f.width else 0.0 for f in fields_of(kind)[3:]
            if f.proto == "double" and not f.optional}


def decode(data: bytes, kind: str, robots_allowed: Collection[int]) -> list[tuple[int, dict[str, Any]]]:
    """The (robot, message) records of a packed message, in robot order (decode_table, checked)."""
    table = decode_table(data, kind, robots_allowed)
    return [(robot, payload) for robot, (_, payload) in zip(table.robots, table.records(), strict=True)]


def _offsets(data: bytes) -> list[tuple[int, int, int, int]]:
    """(number, key start, value start, value end) of every field of a message (its wire
    checked by :func:`fields`): where each field's bytes are."""
    out = []
    at, end = 0, len(data)
    while at < end:
        start = at
        key, at = read_varint(data, at)
        number, wire = key >> 3, key & 7
        if wire == _VARINT:
            _, after = read_varint(data, at)
        elif wire == _FIXED64:
            after = at + 8
        elif wire == _FIXED32:
            after = at + 4
        else:
            size, at = read_varint(data, at)
            after = at + size
        out.append((number, start, at, after))
        at = after
    return out


def decode_stack(datas: list[bytes], kind: str, robots_allowed: Collection[int]) -> Stack | None:
    """:func:`decode_table` of T messages of ``kind`` as one :class:`columns.Stack`; None if
    they are not all of the same robots.  Its ``first_lines`` are each message's run id and
    tick as the JSON ``{"run_id": ..., "tick": k}`` (what flowform replay compares).

    Messages of one length are decoded together: the first is decoded and checked in full;
    the others must have the same bytes everywhere but in the tick's value and the doubles
    (then they differ from it only in floats and tick: their floats are checked, as their
    schema allows, and read straight from the bytes); a message that differs otherwise is
    decoded on its own.  A run's messages come in a few lengths, so a tick costs a byte copy."""
    if not datas:
        return None
    t = len(datas)
    by_length: dict[int, list[int]] = {}
    for k, data in enumerate(datas):
        by_length.setdefault(len(data), []).append(k)
    tables: dict[int, Table] = {}  # the messages decoded on their own
    groups = []  # (ticks, first table, their bytes as an array, the first one's skeleton)
    for ticks in by_length.values():
        first = datas[ticks[0]]
        table = decode_table(first, kind, robots_allowed)
        tables[ticks[0]] = table
        if len(ticks) == 1:
            continue
        skeleton = _skeleton_of(first, kind, table)
        if skeleton is None:  # each on its own
            for k in ticks[1:]:
                tables[k] = decode_table(datas[k], kind, robots_allowed)
            continue
        block = np.frombuffer(b"".join(datas[k] for k in ticks), dtype=np.uint8).reshape(len(ticks), len(first))
        same = (block[:, skeleton.fixed] == skeleton.values).all(axis=1)
        if skeleton.tick is not None:  # the tick's varint keeps its length, so its last byte must end it
            start, end = skeleton.tick
            same &= block[:, end - 1] < 0x80
            if end - start > 1:
                same &= (block[:, start:end - 1] >= 0x80).all(axis=1)
        rows = np.flatnonzero(same)
        for r in np.flatnonzero(~same).tolist():
            tables[ticks[r]] = decode_table(datas[ticks[r]], kind, robots_allowed)
        if len(rows) > 1:
            groups.append(([ticks[r] for r in rows.tolist()], table, block[rows], skeleton))
    robots = next(iter(tables.values())).robots
    if any(table.robots != robots for table in tables.values()):
        return None
    m = len(robots)
    doubles = [f for f in fields_of(kind)[3:] if f.proto == "double"]
    out: dict[str, np.ndarray] = {}
    constants: list[dict[str, dict[int, Any]]] = [{}] * t
    heads: list[dict[str, Any]] = [{}] * t
    for k, table in tables.items():
        heads[k] = dict(table.common)
        constants[k] = {name: v for name, v in table.fields if isinstance(v, dict)}
    for f in doubles:
        present = [dict(table.fields).get(f.name) for table in tables.values()]
        if all(p is None for p in present) and not any(f.name == d[0] for g in groups for d in g[3].doubles):
            continue
        column = out[f.name] = np.full((t, m, f.width) if f.width else (t, m), np.nan)
        for k, table in tables.items():
            value = dict(table.fields).get(f.name)
            if value is not None:
                column[k] = value
    for ticks, table, block, skeleton in groups:
        at = np.array(ticks, dtype=np.intp)
        for name, start, end, width, optional in skeleton.doubles:
            values = block[:, start:end].copy().view("<f8").astype(float)
            bad = ~np.isfinite(values) & ~(np.isnan(values) if optional else False)
            if bad.any():
                raise MessageError(f"field '{name}': a float is {'infinite' if optional else 'NaN or infinite'}")
            out[name][at] = values.reshape((len(ticks), m, width) if width else (len(ticks), m))
        shared = {name: v for name, v in table.fields if isinstance(v, dict)}
        if skeleton.tick is None:
            tick_values = [None] * len(ticks)
        else:
            start, end = skeleton.tick
            raw = block[:, start:end].astype(np.uint64) & np.uint64(0x7F)
            shifts = (7 * np.arange(raw.shape[1])).astype(np.uint64)
            tick_values = (raw << shifts).sum(axis=1).tolist()
        for k, tick in zip(ticks, tick_values, strict=True):
            constants[k] = shared
            heads[k] = {"run_id": table.common["run_id"], "tick": tick} if table.common else {}
    firsts = [codec.encode(head) for head in heads]
    return Stack(kind, list(robots), firsts, out, constants)
