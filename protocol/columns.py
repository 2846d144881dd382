"""Columns: the messages of one kind in one tick, of every robot, as one recorded message.

A recording stores each every-tick per-robot kind (spec.in_columns: poses, bearings,
commands, estimates, moving obstacles' poses) as one message per tick instead of one per
robot.  Why: at n = 100 a tick has about 400 such messages; one MCAP record each cost more
CPU than the tick itself, and their float digits compress to about 8 bytes a number, where
the numbers' own bytes, grouped by field and by byte position, compress to about 5.

Layout of a columns message (bytes)::

    header JSON  b"\\n"  float block

* header: ``{"robots": [i, ...], "records": [template, ...], "use": [t, ...]}`` -- the robots
  (topic indices) in increasing order; one template per distinct record shape; ``use[r]``: the
  template of ``robots[r]``.  A template is the record's JSON object with every float replaced
  by ``null`` and every list of floats by a list of ``null`` (messages never hold null: a field
  left at None is left out); everything else (run_id, tick, status, ...) is in it as is.
* float block: the floats of template 0's robots, then template 1's, ...; within a template
  field by field (a list field element by element), robot by robot: an (N,) array of IEEE-754
  doubles, stored byte-shuffled (byte 0 of every double, then byte 1, ..., byte 7; little
  endian), which is what lets zstd find the repeated sign, exponent and leading mantissa bits.

A record rebuilt from its template and its floats is the message that was written, value for
value and key for key (so it encodes to the same JSON bytes); encoding is deterministic, so the
same messages give the same bytes.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Collection
from typing import Any

import numpy as np

from flowform_protocol import codec
from flowform_protocol.codec import MessageError

Payload = dict[str, Any]


def _is_floats(column: list[Any]) -> int | None:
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


def _constant(column: list[Any]) -> bool:
    """Whether every value of ``column`` is the same JSON value (``1``, ``1.0`` and ``true`` differ)."""
    kinds = set(map(type, column))
    if len(kinds) == 1 and kinds <= {str, int, bool}:
        return len(set(column)) == 1
    first = codec.encode({"v": column[0]})
    return all(codec.encode({"v": v}) == first for v in column[1:])


def _uniform(rows: list[tuple[Any, ...]]) -> bool:
    """Whether every column of ``rows`` is floats (of one width) or one constant value."""
    return all(_is_floats(list(col)) is not None or _constant(list(col)) for col in zip(*rows, strict=True))


def _shape(row: tuple[Any, ...]) -> bytes:
    """A row's floats as their widths, its other values as they are: rows of one shape fill one template."""
    widths = [_is_floats([v]) for v in row]
    return codec.encode({"v": [v if w is None else ["float", w] for v, w in zip(row, widths, strict=True)]})


def encode(records: list[tuple[int, Payload]]) -> bytes:
    """One columns message of ``records``: (robot, payload), robots increasing.  ValueError for
    a float that is NaN or infinite (it is not JSON)."""
    groups: dict[Any, list[int]] = {}  # template key -> positions in records
    for pos, (_, payload) in enumerate(records):
        groups.setdefault(tuple(payload), []).append(pos)
    shapes: list[list[int]] = []
    for positions in groups.values():
        rows = [tuple(records[p][1].values()) for p in positions]
        if _uniform(rows):
            shapes.append(positions)
            continue
        split: dict[bytes, list[int]] = {}  # the rare mixed group (e.g. re-linked bearings): by its constants
        for p, row in zip(positions, rows, strict=True):
            split.setdefault(_shape(row), []).append(p)
        shapes += split.values()
    shapes.sort(key=lambda positions: positions[0])
    use = [0] * len(records)
    templates, blocks = [], []
    for t, positions in enumerate(shapes):
        for p in positions:
            use[p] = t
        payloads = [records[p][1] for p in positions]
        template = {}
        for name in payloads[0]:
            column = [m[name] for m in payloads]
            width = _is_floats(column)
            if width is None:
                template[name] = column[0]
                continue
            template[name] = None if width == 0 else [None] * width
            values = np.array(column, dtype="<f8")
            blocks.append(values if width == 0 else values.T.ravel())
        templates.append(template)
    floats = np.concatenate(blocks) if blocks else np.zeros(0, dtype="<f8")
    if not np.isfinite(floats).all():
        raise ValueError("Out of range float values are not JSON compliant")
    header = codec.encode({"robots": [robot for robot, _ in records], "records": templates, "use": use})
    return header + b"\n" + floats.view(np.uint8).reshape(-1, 8).T.tobytes()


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


def decode(data: bytes, kind: str, robots_allowed: Collection[int]) -> list[tuple[int, Payload]]:
    """The (robot, payload) records of a columns message of ``kind``, each payload checked
    against the kind's schema; MessageError (one line) for anything malformed."""
    text, sep, block = bytes(data).partition(b"\n")
    if not sep:
        raise MessageError("columns: no header line")
    header = codec.decode(text)
    robots, templates, use = header.get("robots"), header.get("records"), header.get("use")
    if set(header) != {"robots", "records", "use"} or not isinstance(robots, list) or not isinstance(use, list) \
            or not isinstance(templates, list) or len(use) != len(robots):
        raise MessageError("columns: the header is not {robots, records, use} of equal lengths")
    if not all(type(r) is int and r in robots_allowed for r in robots) or robots != sorted(set(robots)):
        raise MessageError("columns: 'robots' must be increasing indices of this run's robots (or moving obstacles)")
    if not all(type(t) is int and 0 <= t < len(templates) for t in use) \
            or not all(isinstance(t, dict) for t in templates):
        raise MessageError("columns: 'use' must name a template object for every robot")
    members = [[r for r, t in zip(robots, use, strict=True) if t == j] for j in range(len(templates))]
    slots = [_slots(t) for t in templates]
    need = sum(len(m) * sum(w or 1 for _, w in s if w is not None) for m, s in zip(members, slots, strict=True))
    if len(block) != 8 * need:
        raise MessageError(f"columns: the float block holds {len(block)} bytes, the templates need {8 * need}")
    floats = np.frombuffer(block, dtype=np.uint8).reshape(8, need).T.copy().view("<f8").ravel()
    if not np.isfinite(floats).all():
        raise MessageError("columns: a float is NaN or infinite (not a JSON number)")
    out: list[tuple[int, Payload]] = []
    at = 0
    for template, slot, robots_j in zip(templates, slots, members, strict=True):
        count = len(robots_j)
        columns = []
        for name, width in slot:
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
        names = [name for name, _ in slot]
        payloads = [dict(zip(names, row, strict=True)) for row in zip(*columns, strict=True)] if names else \
            [{} for _ in range(count)]
        if payloads:
            codec.check(kind, payloads[0])  # the others differ from it only in finite floats
        out += zip(robots_j, payloads, strict=True)
    out.sort(key=lambda rec: rec[0])
    return out
