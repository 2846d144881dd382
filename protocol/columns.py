"""Columns: the messages of one kind in one tick, of every robot, as one recorded message.

A recording stores each every-tick per-robot kind (spec.in_columns: poses, bearings,
commands, estimates, moving obstacles' poses) as one message per tick instead of one per
robot.  Why: at n = 100 a tick has about 400 such messages; one MCAP record each cost more
CPU than the tick itself, and their float digits compress to about 8 bytes a number, where
the numbers' own bytes, grouped by field and by byte position, compress to about 5.

Layout of a columns message (bytes; also in protocol/README.md, Recordings)::

    first line  b"\n"  second line  b"\n"  float block

* first line: ``{"run_id": ..., "tick": k}``, the fields every record starts with, stated once
  (``{}`` if the records do not all start with the same two);
* second line: ``{"robots": [i, ...], "records": [template, ...], "use": [t, ...]}`` -- the
  robots (topic indices) in increasing order; one template per distinct record shape;
  ``use[r]``: the template of ``robots[r]``.  A template is the record's JSON object (without
  the first line's fields) with every float replaced by ``null`` and every list of floats by a
  list of ``null`` (messages never hold null: a field left at None is left out); everything
  else (status, leader, safety, ...) is in it as is.  It rarely changes from tick to tick, so
  a reader parses it once;
* float block: the floats of template 0's robots, then template 1's, ...; within a template
  field by field (a list field element by element), robot by robot: N IEEE-754 doubles, stored
  byte-shuffled (byte 0 of every double, then byte 1, ..., byte 7; little endian), which is
  what lets zstd find the repeated sign, exponent and leading mantissa bits.

A record rebuilt from its template and its floats is the message that was written, value for
value and key for key (so it encodes to the same JSON bytes); encoding is deterministic, so the
same messages give the same bytes.
"""

from __future__ import annotations

import array
import copy
import dataclasses
import functools
import itertools
import math
import operator
import sys
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowform_protocol import codec, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import BY_KIND

Payload = dict[str, Any]


def _is_floats(column: tuple[Any, ...]) -> int | None:
    """The width of a column of floats (0) or of equally long non-empty lists of floats (w);
    None otherwise."""
    kinds = set(map(type, column))
    if kinds == {float}:
        return 0
    if kinds == {list}:
        widths = set(map(len, column))
        if len(widths) == 1 and 0 not in widths and set(map(type, itertools.chain.from_iterable(column))) == {float}:
            return widths.pop()
    return None


def _constant(column: tuple[Any, ...]) -> bool:
    """Whether every value of ``column`` is the same JSON value (``1``, ``1.0`` and ``true`` differ)."""
    kinds = set(map(type, column))
    if len(kinds) == 1 and kinds <= {str, int, bool}:
        return len(set(column)) == 1
    first = codec.encode({"v": column[0]})
    return all(codec.encode({"v": v}) == first for v in column[1:])


def _widths(columns: list[tuple[Any, ...]]) -> list[int | None] | None:
    """Per column its float width (_is_floats) or None for a constant; None if some column is neither."""
    widths = [_is_floats(col) for col in columns]
    return widths if all(w is not None or _constant(col) for w, col in zip(widths, columns, strict=True)) else None


def _shape(row: tuple[Any, ...]) -> bytes:
    """A row's floats as their widths, its other values as they are: rows of one shape fill one template."""
    widths = [_is_floats((v,)) for v in row]
    return codec.encode({"v": [v if w is None else ["float", w] for v, w in zip(row, widths, strict=True)]})


#: The fields every message starts with (messages.py): stated once per message, on the first line.
COMMON = ("run_id", "tick")


def encode(records: list[tuple[int, Payload]]) -> bytes:
    """One columns message of ``records``: (robot, payload), robots increasing.  ValueError for
    a float that is NaN or infinite (it is not JSON)."""
    robots = [robot for robot, _ in records]
    if not all(map(operator.lt, robots, itertools.islice(robots, 1, None))):
        raise ValueError(f"columns: robots must be increasing, got {robots[:20]}")  # one message a robot a tick
    names_of = list(map(tuple, (payload for _, payload in records)))
    groups: dict[tuple[str, ...], list[int]] = {}  # field names -> positions in records
    if names_of and names_of.count(names_of[0]) == len(names_of):  # the common case: one key order
        groups[names_of[0]] = list(range(len(records)))
    else:
        for pos, names in enumerate(names_of):
            groups.setdefault(names, []).append(pos)
    # (positions, field names, columns, widths) of each template
    shapes: list[tuple[list[int], tuple[str, ...], list[tuple[Any, ...]], list[int | None]]] = []
    for names, positions in groups.items():
        rows = [tuple(records[p][1].values()) for p in positions]
        columns = list(zip(*rows, strict=True))
        widths = _widths(columns)
        if widths is not None:
            shapes.append((positions, names, columns, widths))
            continue
        split: dict[bytes, list[int]] = {}  # the rare mixed group (e.g. re-linked bearings): by its constants
        for p, row in zip(positions, rows, strict=True):
            split.setdefault(_shape(row), []).append(p)
        for part in split.values():
            columns = list(zip(*(tuple(records[p][1].values()) for p in part), strict=True))
            shapes.append((part, names, columns, _widths(columns)))  # type: ignore[arg-type]
    shapes.sort(key=lambda shape: shape[0][0])
    use = [0] * len(records)
    templates, floats = [], array.array("d")
    for t, (positions, names, columns, widths) in enumerate(shapes):
        if t:
            for p in positions:
                use[p] = t
        template: Payload = {}
        for name, column, width in zip(names, columns, widths, strict=True):
            if width is None:
                template[name] = column[0]
            elif width == 0:
                template[name] = None
                floats.extend(column)
            else:
                template[name] = [None] * width
                flat = list(itertools.chain.from_iterable(column))
                for element in range(width):  # element by element
                    floats.extend(flat[element::width])
        templates.append(template)
    if not math.isfinite(sum(floats)) and not all(map(math.isfinite, floats)):  # (a finite sum can overflow)
        raise ValueError("Out of range float values are not JSON compliant")
    if sys.byteorder != "little":
        floats.byteswap()
    raw = floats.tobytes()
    common = {name: templates[0][name] for name in COMMON if templates and name in templates[0]}
    if len(common) == len(COMMON) and all(tuple(t)[:len(COMMON)] == COMMON and all(
            t[name] == value and type(t[name]) is type(value) for name, value in common.items()) for t in templates):
        templates = [{name: v for name, v in t.items() if name not in common} for t in templates]
    else:
        common = {}
    first = codec.encode(common)
    return b"".join([first, b"\n", _second_line(robots, templates, use), b"\n",
                     *(raw[byte::8] for byte in range(8))])  # byte-shuffled


def encode_table(robots: list[int], common: Payload, fields: list[tuple[str, np.ndarray | dict[int, Any]]],
                 optional: Collection[str] = ()) -> bytes:
    """:func:`encode` of records given as arrays, without building them: record r is robot
    ``robots[r]``'s ``{**common, name: fields[name][r], ...}`` in ``fields`` order (``common``:
    the message's ``run_id`` and ``tick``, in that order, or nothing), where each field is

    * (M,) floats, or (M, w) for a list of w floats; one named in ``optional`` is left out of
      the records whose value is NaN (as a message leaves out a field set to None);
    * or a dict {r: value} of a field that is not a float (a status, a leader's index, a
      flag): in record r with that value, left out of the records not in the dict.

    The same bytes as :func:`encode` of those records (tested); ValueError for a float that
    is NaN (in a field not optional) or infinite."""
    if not all(map(operator.lt, robots, itertools.islice(robots, 1, None))):
        raise ValueError(f"columns: robots must be increasing, got {robots[:20]}")
    if tuple(common) not in ((), COMMON):
        raise ValueError(f"columns: common must be {{}} or {{{', '.join(COMMON)}}} in that order, got {list(common)}")
    if not robots:
        return encode([])
    m = len(robots)
    values = [v if isinstance(v, dict) else np.asarray(v, dtype=float) for _, v in fields]
    if any(len(v) != m for v in values if not isinstance(v, dict)):
        raise ValueError("columns: every field needs one value per robot")
    # the records' shapes: which optional floats each has (bits of a code), and its values of
    # the dict fields; a template per shape, in order of the shape's first record (as encode
    # orders them)
    code = np.zeros(m, dtype=np.int64)
    for f, ((name, _), v) in enumerate(zip(fields, values, strict=True)):
        if name in optional and not isinstance(v, dict):
            code |= (~np.isnan(v)).astype(np.int64) << f
    sparse: dict[int, list[tuple[int, Any]]] = {}  # record -> its (field, value) of the dict fields
    for f, v in enumerate(values):
        if isinstance(v, dict):
            for r, value in v.items():
                if not 0 <= r < m or value is None or isinstance(value, float):
                    raise ValueError(f"columns: field '{fields[f][0]}' has a float, a null or a record {r} "
                                     "out of range")
                sparse.setdefault(r, []).append((f, value))
    groups: list[tuple[int, dict[int, Any], slice | np.ndarray]] = []  # (code, dict fields' values, records)
    one_code = bool(code.min() == code.max())
    if not sparse and one_code:  # the common case: one shape
        groups.append((int(code[0]), {}, slice(None)))
    elif one_code and len(sparse) < m // 2:  # a few records with a flag (the leader's status, safety)
        plain = np.ones(m, dtype=bool)
        plain[list(sparse)] = False
        members_of: dict[Any, list[int]] = {}
        for r in sorted(sparse):
            members_of.setdefault(_shape_key(sparse[r]), []).append(r)
        firsts = [(rows[0], key, np.array(rows)) for key, rows in members_of.items()]
        if plain.any():
            firsts.append((int(np.argmax(plain)), None, np.flatnonzero(plain)))
        groups += [(int(code[0]), {} if key is None else dict(sparse[rows[0]]), rows)
                   for _, key, rows in sorted(firsts, key=lambda item: item[0])]
    else:
        keys: list[Any] = code.tolist()
        for r, items in sparse.items():
            keys[r] = (keys[r], _shape_key(items))
        members: dict[Any, list[int]] = {}
        for r, key in enumerate(keys):
            members.setdefault(key, []).append(r)
        groups += [(key if type(key) is int else key[0], dict(sparse.get(rows[0], ())), np.array(rows))
                   for key, rows in members.items()]
    use = np.zeros(m, dtype=np.int64)
    templates, blocks = [], []
    for t, (bits, constants, rows) in enumerate(groups):
        use[rows] = t
        template: Payload = {}
        for f, ((name, _), v) in enumerate(zip(fields, values, strict=True)):
            if isinstance(v, dict):
                if f in constants:
                    template[name] = constants[f]
                continue
            if name in optional and not (bits >> f) & 1:
                continue
            part = v[rows]
            if part.ndim == 1:
                template[name] = None
                blocks.append(part)
            else:
                template[name] = [None] * part.shape[1]
                blocks.append(part.T.reshape(-1))  # element by element, robot by robot
        templates.append(template)
    floats = np.concatenate(blocks) if blocks else np.zeros(0)
    if not np.isfinite(floats).all():
        raise ValueError("Out of range float values are not JSON compliant")
    shuffled = np.ascontiguousarray(floats.astype("<f8", copy=False).view(np.uint8).reshape(-1, 8).T).tobytes()
    return b"".join([codec.encode(dict(common)), b"\n", _second_line(list(robots), templates, use.tolist()), b"\n",
                     shuffled])


def _shape_key(items: list[tuple[int, Any]]) -> tuple:
    """A record's (field, value) of encode_table's dict fields as a key: with each value's type,
    since 1 and true are different JSON (a list or object as its JSON)."""
    return tuple((f, type(value), value if isinstance(value, (str, int)) else codec.encode(value))
                 for f, value in items)


@functools.cache
def payloads_of(fields: tuple[str, ...]) -> Callable[[Iterable[tuple]], list[Payload]]:
    """rows -> payloads {fields[0]: row[0], ...}: a comprehension of dict displays made from the
    field names (what dataclasses does for its methods), about twice as fast as dict(zip(...))
    per row (the per-robot records of a tick)."""
    if not fields or not all(f.isidentifier() for f in fields):
        raise ValueError(f"payload fields must be identifiers, got {fields}")
    names = [f"v{j}" for j in range(len(fields))]
    body = ", ".join(f"{field!r}: {v}" for field, v in zip(fields, names, strict=True))
    return eval(f"lambda rows: [{{{body}}} for {', '.join(names)}, in rows]")  # the names are identifiers (checked)


@dataclass(frozen=True)
class Table:
    """The records of one per-robot kind in one tick as arrays (:func:`encode_table`'s
    arguments): how the in-process runner passes poses, bearings and commands from node to
    node and into the recording without building a record per robot.  ``records()`` gives
    the records it stands for (what a node would have sent)."""

    kind: str
    robots: list[int]
    common: Payload
    fields: list[tuple[str, np.ndarray | dict[int, Any]]]
    optional: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        optional = [isinstance(v, dict) or name in self.optional for name, v in self.fields]
        if optional != sorted(optional) or any(np.ndim(v) != 1 for name, v in self.fields
                                               if name in self.optional and not isinstance(v, dict)):
            raise ValueError(f"{self.kind} table: the optional fields (one float or a dict each) must come last")

    def column(self, name: str) -> np.ndarray | dict[int, Any]:
        """The values of field ``name`` (an array, or the dict of a field on some records)."""
        return next(v for field, v in self.fields if field == name)

    def flags(self, name: str) -> dict[int, Any]:
        """{record: value} of a field that is not a float (a status, a re-linked leader, a
        safety flag): the records that have it; {} if none has (a decoded table leaves it out)."""
        values = next((v for field, v in self.fields if field == name), {})
        if not isinstance(values, dict):
            raise ValueError(f"{self.kind} table: '{name}' is a float field")
        return values

    def encode_legacy(self) -> bytes:
        """The columns message of these records (the layout above, of recordings made before
        the packed messages); for tests of reading those."""
        return encode_table(self.robots, self.common, self.fields, self.optional)

    def take(self, rows: list[int]) -> Table:
        """The table of records ``rows`` (increasing positions) only."""
        index = np.asarray(rows, dtype=np.intp)
        new = {old: r for r, old in enumerate(rows)}
        fields = [(name, {new[r]: v for r, v in col.items() if r in new} if isinstance(col, dict) else col[index])
                  for name, col in self.fields]
        return Table(self.kind, [self.robots[r] for r in rows], self.common, fields, self.optional)

    def row(self, r: int) -> Payload:
        """The payload of record r (robot ``robots[r]``)."""
        payload = dict(self.common)
        for name, v in self.fields:
            value = v.get(r) if isinstance(v, dict) else v[r]
            if isinstance(value, np.ndarray):
                payload[name] = value.tolist()
            elif isinstance(value, np.floating):
                if not (name in self.optional and np.isnan(value)):
                    payload[name] = float(value)
            elif value is not None:
                payload[name] = value
        return payload

    def records(self) -> list[tuple[str, Payload]]:
        """(topic, payload) of every record, robot by robot (as messages.py builds them: the
        optional fields, a message's last ones, added in order where present)."""
        m = len(self.robots)
        required = [(name, v) for name, v in self.fields if not isinstance(v, dict) and name not in self.optional]
        names = tuple(self.common) + tuple(name for name, _ in required)
        values = [[v] * m for v in self.common.values()] + [v.tolist() for _, v in required]
        payloads = payloads_of(names)(zip(*values, strict=True)) if names else [{} for _ in range(m)]
        for name, v in self.fields[len(required):]:
            if isinstance(v, dict):
                for r, value in v.items():
                    payloads[r][name] = value
            else:
                for r in np.flatnonzero(~np.isnan(v)).tolist():
                    payloads[r][name] = float(v[r])
        return list(zip([topics.topic(self.kind, robot) for robot in self.robots], payloads, strict=True))


#: The second lines made lately, by (robots, templates, use): a run's rarely change.
_SECOND_LINES: dict[tuple[tuple[int, ...], bytes, tuple[int, ...]], bytes] = {}


def _second_line(robots: list[int], templates: list[Payload], use: list[int]) -> bytes:
    """codec.encode({"robots": robots, "records": templates, "use": use}), from a small cache:
    the two lists of robot length are most of its cost, and they repeat from tick to tick."""
    key = (tuple(robots), repr(templates), tuple(use))  # (repr tells 1, 1.0 and True apart)
    line = _SECOND_LINES.get(key)
    if line is None:
        if len(_SECOND_LINES) >= 64:
            _SECOND_LINES.clear()
        line = _SECOND_LINES[key] = codec.encode({"robots": robots, "records": templates, "use": use})
    return line


def _slots(template: Payload) -> list[tuple[str, int | None]]:
    """(field, width) of a template: width 0 for a float, w for a list of w floats, None for a
    constant; MessageError for a null anywhere else."""
    out = []
    for name, value in template.items():
        if value is None:
            out.append((name, 0))
        elif isinstance(value, list) and value and all(v is None for v in value):
            out.append((name, len(value)))
        else:
            if None in (value if isinstance(value, list) else ()):
                raise MessageError(f"columns: template field '{name}' mixes null and values")
            out.append((name, None))
    return out


#: A parsed second line: the robots, and per template its fields, its robots and where its
#: floats start; the number of floats.  (Whether the templates were checked with a first
#: line's fields is part of the cache key, decode's ``shapes``.)
Shape = tuple[list[int], list[tuple[Payload, list[tuple[str, int | None]], list[int], int]], int]


def _parse_shape(text: bytes, robots_allowed: Collection[int]) -> Shape:
    header = codec.decode(text)
    robots, templates, use = header.get("robots"), header.get("records"), header.get("use")
    if set(header) != {"robots", "records", "use"} or not isinstance(robots, list) or not isinstance(use, list) \
            or not isinstance(templates, list) or len(use) != len(robots):
        raise MessageError("columns: the second line is not {robots, records, use} of equal lengths")
    if not all(type(r) is int and r in robots_allowed for r in robots) or robots != sorted(set(robots)):
        raise MessageError("columns: 'robots' must be increasing indices of this run's robots (or moving obstacles)")
    if not all(type(t) is int and 0 <= t < len(templates) for t in use) \
            or not all(isinstance(t, dict) and not set(COMMON) & set(t) for t in templates):
        raise MessageError("columns: 'use' must name a template object (without run_id, tick) for every robot")
    parts, at = [], 0
    for j, template in enumerate(templates):
        members = [r for r, t in zip(robots, use, strict=True) if t == j]
        slots = _slots(template)
        parts.append((template, slots, members, at))
        at += len(members) * sum(w or 1 for _, w in slots if w is not None)
    return robots, parts, at


#: A second line longer than this is parsed every time rather than cached (a 100-robot run's is
#: about 1 KB): a peer sending ever new long ones cannot fill memory.
_CACHED_SHAPE_BYTES = 64 * 1024


def _parse(data: bytes, kind: str, robots_allowed: Collection[int], shapes: dict[tuple[bool, bytes], Shape] | None,
           limit: float | None = None) -> tuple[Payload, Shape, np.ndarray]:
    """The first line's fields, the parsed second line and the floats of a columns message, all
    checked (each template against the kind's schema, every float finite, and within
    ``limit`` in magnitude if given); MessageError for anything malformed."""
    first, sep1, rest = bytes(data).partition(b"\n")
    text, sep2, block = rest.partition(b"\n")
    if not (sep1 and sep2):
        raise MessageError("columns: not three parts (first line, second line, floats)")
    common = codec.decode(first)
    if common and (tuple(common) != COMMON or type(common["run_id"]) is not str or type(common["tick"]) is not int
                   or common["tick"] < 0):
        raise MessageError("columns: the first line is not {} or {run_id: text, tick: integer >= 0}")
    shapes = {} if shapes is None else shapes
    key = (bool(common), text)
    shape = shapes.get(key)
    cached = shape is not None
    if not cached:
        shape = _checked_shape(text, kind, common, robots_allowed)
    need = shape[2]
    if len(block) != 8 * need:
        raise MessageError(f"columns: the float block holds {len(block)} bytes, the templates need {8 * need}")
    floats = _unshuffled(block, 1, need)[0]
    if limit is not None and not (np.abs(floats) <= limit).all():
        raise MessageError(f"columns: a float of magnitude above {limit:g}")
    if not cached and len(text) <= _CACHED_SHAPE_BYTES:  # cached once the whole message passed
        if len(shapes) > 1000:  # a shape per tick: not the common case, keep memory bounded
            shapes.clear()
        shapes[key] = shape
    return common, shape, floats


def _unshuffled(blocks: bytes, count: int, need: int) -> np.ndarray:
    """``count`` float blocks of ``need`` byte-shuffled doubles each (module docstring), one
    after the other, as (count, need) floats; MessageError for one that is not finite."""
    floats = np.frombuffer(blocks, dtype=np.uint8).reshape(count, 8, need).transpose(0, 2, 1).copy()
    floats = floats.view("<f8").reshape(count, need)
    if not np.isfinite(floats).all():
        raise MessageError("columns: a float is NaN or infinite (not a JSON number)")
    return floats


def _checked_shape(text: bytes, kind: str, common: Payload, robots_allowed: Collection[int]) -> Shape:
    """The parsed second line ``text``, each template checked against the kind's schema once
    (with the first line's fields ``common``): its records differ only in finite floats and in
    the first line's run_id and tick, which the caller checks."""
    shape = _parse_shape(text, robots_allowed)
    for template, slots, _, _ in shape[1]:
        codec.check(kind, {**common, **{name: template[name] if w is None else 0.0 if w == 0 else [0.0] * w
                                        for name, w in slots}})
    return shape


def decode(data: bytes, kind: str, robots_allowed: Collection[int],
           shapes: dict[tuple[bool, bytes], Shape] | None = None) -> list[tuple[int, Payload]]:
    """The (robot, payload) records of a columns message of ``kind``, in robot order, each
    payload checked against the kind's schema; MessageError (one line) for anything malformed.
    ``shapes``: parsed second lines by their bytes, kept across the messages of one channel (a
    run's shape rarely changes from tick to tick)."""
    common, (_, parts, _), floats = _parse(data, kind, robots_allowed, shapes)
    out: list[tuple[int, Payload]] = []
    for template, slots, members, at in parts:
        count = len(members)
        names = list(common)
        columns: list[list[Any]] = [[v] * count for v in common.values()]
        for name, width in slots:
            names.append(name)
            if width is None:
                value = template[name]
                mutable = isinstance(value, (list, dict))
                columns.append([copy.deepcopy(value) for _ in range(count)] if mutable else [value] * count)
            elif width == 0:
                columns.append(floats[at:at + count].tolist())
                at += count
            else:
                columns.append(floats[at:at + width * count].reshape(width, count).T.tolist())
                at += width * count
        payloads = [dict(zip(names, row, strict=True)) for row in zip(*columns, strict=True)] if names else \
            [{} for _ in range(count)]
        out += zip(members, payloads, strict=True)
    if len(parts) > 1:
        out.sort(key=lambda rec: rec[0])
    return out


def decode_table(data: bytes, kind: str, robots_allowed: Collection[int],
                 shapes: dict[tuple[bool, bytes], Shape] | None = None, limit: float | None = None) -> Table:
    """:func:`decode` as a :class:`Table` (arrays, no record per robot): what a bus peer does
    with a columns record (protocol/frames.py).  The fields are in the kind's message order;
    a field on only some records is an optional float (NaN elsewhere) or, if not a float, a
    dict field.  MessageError also for a field that is a float on some records and not on
    others, or a list of floats on only some, or a float field given as a constant (no message
    of the protocol does any of these).  ``limit``: the largest magnitude of a float (the bus's)."""
    common, shape, floats = _parse(data, kind, robots_allowed, shapes, limit)
    entry = _LAYOUTS.get(id(shape))
    if entry is None or entry[0] is not shape or entry[1] != kind:
        if len(_LAYOUTS) > 256:
            _LAYOUTS.clear()
        entry = _LAYOUTS[id(shape)] = (shape, kind, _layout(shape, kind))  # holds shape: its id stays its own
    robots, order, optional, fills, sparse, whole = entry[2]
    m = len(robots)
    arrays: dict[str, np.ndarray] = {}
    if whole:  # one template, every field on every record: views of the floats
        for name, width, at, _ in fills:
            arrays[name] = floats[at:at + m] if width == 0 else floats[at:at + width * m].reshape(width, m).T
    else:
        for name, width, at, rows in fills:
            column = arrays.get(name)
            if column is None:
                column = arrays[name] = np.full((m, width) if width else m, np.nan)
            count = len(rows)
            part = floats[at:at + (width or 1) * count]
            column[rows] = part if width == 0 else part.reshape(width, count).T
    fields = [(name, arrays[name] if name in arrays else {r: copy.deepcopy(v) if isinstance(v, (list, dict)) else v
                                                         for r, v in sparse[name].items()}) for name in order]
    return Table(kind, list(robots), common, fields, optional)


#: decode_table's layout of each parsed shape lately seen, by the shape's id (with the shape).
_LAYOUTS: dict[int, tuple[Shape, str, tuple]] = {}


@dataclass
class Stack:
    """The columns messages of one channel, tick after tick, decoded at once (:func:`decode_stack`):
    what ``flowform replay`` compares with the ticks it recomputes.

    ``first_lines`` are each message's first line as recorded (bytes, not parsed: compare them
    with the expected ``{"run_id": ..., "tick": k}``); ``fields`` each float field as a (T, m)
    array, or (T, m, w) for a list of w floats, NaN where a record leaves an optional one out;
    ``constants`` for each message its fields that are not floats ({field: {row: value}}, the
    same object for messages of the same shape)."""

    kind: str
    robots: list[int]
    first_lines: list[bytes]
    fields: dict[str, np.ndarray]
    constants: list[dict[str, dict[int, Any]]]


def decode_stack(datas: list[bytes], kind: str, robots_allowed: Collection[int]) -> Stack | None:
    """:func:`decode_table` of T messages of ``kind`` at once, as one :class:`Stack`; None if
    they are not all of the same robots.  MessageError (one line) for a malformed one.

    Each distinct second line is parsed and checked once (a run has a few), and the float
    blocks of a shape are un-shuffled together, so a tick costs a split and a byte copy."""
    if not datas:
        return None
    firsts, texts, blocks = [], [], []
    for data in datas:
        first, sep1, rest = data.partition(b"\n")
        text, sep2, block = rest.partition(b"\n")
        if not (sep1 and sep2):
            raise MessageError("columns: not three parts (first line, second line, floats)")
        firsts.append(first)
        texts.append(text)
        blocks.append(block)
    by_text: dict[bytes, list[int]] = {}
    for k, text in enumerate(texts):
        by_text.setdefault(text, []).append(k)
    layouts = []
    for text, ticks in by_text.items():
        common = codec.decode(firsts[ticks[0]])
        if tuple(common) != COMMON:
            raise MessageError("columns: the first line is not {run_id: text, tick: integer >= 0}")
        shape = _checked_shape(text, kind, common, robots_allowed)
        layouts.append((ticks, shape, _layout(shape, kind)))
    robots = layouts[0][2][0]
    if any(layout[0] != robots for _, _, layout in layouts):
        return None
    t, m = len(datas), len(robots)
    fields: dict[str, np.ndarray] = {}
    constants: list[dict[str, dict[int, Any]]] = [{}] * t
    for ticks, shape, (_, _, _, fills, sparse, _) in layouts:
        need = shape[2]
        if any(len(blocks[k]) != 8 * need for k in ticks):
            raise MessageError(f"columns: a float block does not hold the {8 * need} bytes its templates need")
        floats = _unshuffled(b"".join(blocks[k] for k in ticks), len(ticks), need)
        at_ticks = np.array(ticks, dtype=np.intp)
        for name, width, at, rows in fills:
            column = fields.get(name)
            if column is None:
                column = fields[name] = np.full((t, m, width) if width else (t, m), np.nan)
            count = len(rows)
            part = floats[:, at:at + (width or 1) * count]
            if width:
                column[at_ticks[:, None], rows[None, :]] = part.reshape(len(ticks), width, count).transpose(0, 2, 1)
            else:
                column[at_ticks[:, None], rows[None, :]] = part
        for k in ticks:
            constants[k] = sparse
    return Stack(kind, list(robots), firsts, fields, constants)


def _layout(shape: Shape, kind: str) -> tuple:
    """How decode_table fills a table from the floats of a shape: (robots, field order,
    optional floats, [(field, width, first float, rows)], the dict fields' values by record,
    whether one template holds every field of every record); MessageError as decode_table."""
    robots, parts, _ = shape
    m = len(robots)
    row_of = {robot: r for r, robot in enumerate(robots)}
    widths: dict[str, set[int | None]] = {}  # field -> its widths over the templates (None: a constant)
    for _, slots, _, _ in parts:
        for name, width in slots:
            widths.setdefault(name, set()).add(width)
    order = [name for name in BY_KIND[kind]._FIELDS if name in widths]
    if len(order) < len(widths):
        raise MessageError(f"columns: a template has a field that is not a {kind} field")
    optional = []
    sparse: dict[str, dict[int, Any]] = {}
    for name in order:
        kinds = widths[name]
        if None in kinds and name in _float_fields(kind):
            raise MessageError(f"columns: field '{name}' is a number given as a constant (floats go in the block)")
        if kinds == {None}:
            sparse[name] = {}
            continue
        if None in kinds or len(kinds) > 1:
            raise MessageError(f"columns: field '{name}' is floats on some records and not on others")
        width = next(iter(kinds))
        present = sum(len(members) for _, slots, members, _ in parts if (name, width) in slots)
        if present < m or name in _optional_fields(kind):
            if present < m and width:
                raise MessageError(f"columns: the list of floats '{name}' is on some records only")
            optional.append(name)
    fills = []
    for template, slots, members, at in parts:
        rows = np.array([row_of[robot] for robot in members], dtype=np.intp)
        for name, width in slots:
            if width is None:
                sparse[name].update((int(r), template[name]) for r in rows)
            else:
                fills.append((name, width, at, rows))
                at += (width or 1) * len(rows)
    whole = len(parts) == 1 and not sparse and len(fills) == len(order)
    layout = (list(robots), order, tuple(optional), fills, sparse, whole)
    try:  # the table's rules (e.g. a float field given as a constant on every record): checked once
        Table(kind, list(robots), {}, [(name, np.zeros(0) if name not in sparse else {}) for name in order],
              tuple(optional))
    except ValueError as exc:
        raise MessageError(f"columns: {exc}") from None
    return layout


@functools.cache
def _optional_fields(kind: str) -> frozenset[str]:
    """The fields a message of ``kind`` may leave out (messages.py: those defaulting to None)."""
    return frozenset(f.name for f in dataclasses.fields(BY_KIND[kind]) if f.default is None)


@functools.cache
def _float_fields(kind: str) -> frozenset[str]:
    """The fields of ``kind`` that are a float or a list of floats (messages.py's types)."""
    return frozenset(f.name for f in dataclasses.fields(BY_KIND[kind]) if "float" in str(f.type))


def table_of(kind: str, records: list[tuple[int, Payload]]) -> Table:
    """The table of (robot, payload) records of ``kind`` (robots increasing, one run and tick),
    payloads already checked: for the few records that come one by one (a lone follower's).
    A number given as an integer in a float field (the schema allows it) becomes that float.
    MessageError for records of different runs or ticks, or a required field missing."""
    if not records:
        return Table(kind, [], {}, [])
    robots = [robot for robot, _ in records]
    if not all(map(operator.lt, robots, itertools.islice(robots, 1, None))):
        raise MessageError(f"columns: robots must be increasing, got {robots[:20]}")
    first = records[0][1]
    common = {name: first[name] for name in COMMON if name in first}
    if any({name: p.get(name) for name in common} != common or (not set(COMMON) <= set(p) and common)
           for _, p in records):
        raise MessageError("columns: records of different runs or ticks")
    floats, optional_names = _float_fields(kind), _optional_fields(kind)
    present = {name for _, p in records for name in p}
    fields: list[tuple[str, np.ndarray | dict[int, Any]]] = []
    optional = []
    for name in BY_KIND[kind]._FIELDS:
        if name in COMMON or name not in present:
            continue
        if name in floats:
            missing = any(name not in p for _, p in records)
            if missing and name not in optional_names:
                raise MessageError(f"columns: field '{name}' is missing on some records")
            column = np.array([p.get(name, math.nan) for _, p in records], dtype=float)
            if name in optional_names:
                optional.append(name)
            fields.append((name, column))
        else:
            fields.append((name, {r: p[name] for r, (_, p) in enumerate(records) if name in p}))
    try:
        return Table(kind, robots, common, fields, tuple(optional))
    except ValueError as exc:
        raise MessageError(f"columns: {exc}") from None


def concat(tables: list[Table]) -> Table:
    """One table of the records of ``tables`` (one kind, one run and tick, no robot twice), in
    robot order: the commands of the leader and of every follower group, as one tick's.
    A field missing from some tables is an optional float (NaN) or a dict field there."""
    if len(tables) == 1:
        return tables[0]
    kind, common = tables[0].kind, tables[0].common
    if any(t.kind != kind or t.common != common for t in tables):
        raise ValueError("columns: concat of tables of different kinds, runs or ticks")
    robots = [robot for t in tables for robot in t.robots]
    if len(set(robots)) < len(robots):
        raise ValueError(f"columns: concat of tables that share a robot ({kind})")
    names = {name for t in tables for name, _ in t.fields}
    fields: list[tuple[str, np.ndarray | dict[int, Any]]] = []
    optional = []
    for name in (n for n in BY_KIND[kind]._FIELDS if n in names):
        parts = [dict(t.fields).get(name) for t in tables]
        if all(p is None or isinstance(p, dict) for p in parts):
            merged: dict[int, Any] = {}
            offset = 0
            for t, p in zip(tables, parts, strict=True):
                merged.update((offset + r, v) for r, v in (p or {}).items())
                offset += len(t.robots)
            fields.append((name, merged))
            continue
        missing = any(p is None for p in parts)
        if any(isinstance(p, dict) for p in parts) or (missing and any(np.ndim(p) != 1 for p in parts
                                                                       if p is not None)):
            raise ValueError(f"columns: field '{name}' is floats in one table and not in another")
        if missing or name in _optional_fields(kind):
            optional.append(name)
        fields.append((name, np.concatenate([np.full(len(t.robots), np.nan) if p is None else p
                                             for t, p in zip(tables, parts, strict=True)])))
    table = Table(kind, robots, common, fields, tuple(optional))
    order = np.argsort(robots, kind="stable")
    return table if bool((np.diff(robots) > 0).all()) else table.take(order.tolist())
