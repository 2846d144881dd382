"""Encoding: UTF-8 JSON, one object per message, compact separators.

Floats are written with Python's shortest round-trip repr, so a decoded float is bit-identical
to the one encoded (replay and the in-process/bus equality rely on it).  NaN and infinity are
refused both ways (they are not JSON: a sender's NaN is its own fault, named, never a frame),
and so is any number of magnitude above limits.MAX_WIRE_NUMBER on reading (``1e999`` parses
as infinity; a huge integer would overflow the first float conversion).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from importlib import resources
from typing import Any

from flowform.limits import MAX_WIRE_NUMBER
from flowform_protocol.spec import KINDS

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


class MessageError(ValueError):
    """A message that is not valid JSON or does not match its schema (one line)."""


#: json.dumps with these options builds a new encoder each call; every message is encoded,
#: so one encoder (the same options, the same bytes) is kept.  allow_nan=False makes the C
#: encoder about 40 % slower per float (an estimate: 11.3 against 8.0 us), so messages are
#: encoded with NaN allowed, and only one whose text could hold a NaN or an infinity (the
#: tokens NaN, Infinity, which no finite float's repr contains) is encoded again strictly.
_ENCODER = json.JSONEncoder(separators=(",", ":"))
_STRICT = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode(payload: dict[str, Any]) -> bytes:
    """The message's bytes; MessageError naming the field if a number is NaN or infinite."""
    text = _ENCODER.encode(payload)
    if "NaN" in text or "Infinity" in text:  # a non-finite number, or only a string that says so
        try:
            _STRICT.encode(payload)
        except ValueError:  # "Out of range float values are not JSON compliant"
            raise MessageError(f"{bad_number(payload) or 'a number'} is not finite: not sent") from None
    return text.encode()


def text(value: Any) -> str:
    """The JSON text :func:`encode` writes, of any value and unchecked (a list of messages at
    once: replay compares a tick's messages as text in one call)."""
    return _ENCODER.encode(value)


def _number_ok(value: Any) -> bool:
    return type(value) in (int, float) and -MAX_WIRE_NUMBER <= value <= MAX_WIRE_NUMBER  # False for NaN


def bad_number(payload: Any, where: str = "") -> str | None:
    """The path of the first number that is not finite or too large (None if all are fine)."""
    if isinstance(payload, dict):
        items: Any = payload.items()
    elif isinstance(payload, list):
        items = enumerate(payload)
    else:
        bad = type(payload) in (int, float) and not _number_ok(payload)
        return (where or "(message)") if bad else None
    for key, value in items:
        found = bad_number(value, f"{where}.{key}" if where else str(key))
        if found is not None:
            return found
    return None


def decode(data: bytes | str) -> dict[str, Any]:
    """A message's object from its UTF-8 JSON bytes; MessageError for anything else."""
    try:
        value = _DECODER.decode(data if isinstance(data, str) else str(data, "utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, NaN or Infinity
        raise MessageError(f"not valid JSON: {exc}") from None
    except RecursionError:
        raise MessageError("not valid JSON: nested too deeply") from None
    if not isinstance(value, dict):
        raise MessageError(f"expected a JSON object, got {type(value).__name__}")
    return value


def no_constant(name: str) -> float:
    """json.loads's ``parse_constant``: NaN and Infinity are not numbers on the wire."""
    raise ValueError(f"{name} is not a JSON number")


#: As _ENCODER: json.loads with an option builds a new decoder each call (and sniffs the
#: bytes' encoding); every message received is decoded, by one decoder, from UTF-8.
_DECODER = json.JSONDecoder(parse_constant=no_constant)


@functools.cache
def schema_bytes(kind: str) -> bytes:
    """The JSON Schema of a message kind, as shipped in protocol/schemas/."""
    return resources.files("flowform_protocol").joinpath("schemas", f"{kind}.schema.json").read_bytes()


@functools.cache
def _validator(kind: str) -> Any:
    import jsonschema  # only for a message that fails the fast check (its error): 30 ms of import

    return jsonschema.Draft202012Validator(json.loads(schema_bytes(kind)))


def validate(kind: str, payload: dict[str, Any]) -> None:
    """Full JSON Schema validation; raise :class:`MessageError` naming the first bad field."""
    import jsonschema

    error = jsonschema.exceptions.best_match(_validator(kind).iter_errors(payload))
    if error is not None:
        where = ".".join(str(p) for p in error.absolute_path) or "(message)"
        raise MessageError(f"{kind} message: {where}: {error.message}")


#: The value of an optional field that is left out (no message holds this object).
_ABSENT = object()


def _test(rule: dict[str, Any], value: str, namespace: dict[str, Any]) -> str:
    """Whether the variable ``value`` fits a schema property's ``rule``, as a Python expression
    (the names it needs put into ``namespace``): inlined, a field costs a few comparisons."""
    kind, enum = rule.get("type"), rule.get("enum")
    if kind == "number":
        test = f"(type({value}) is float or type({value}) is int) and -MAX <= {value} <= MAX"
        if "exclusiveMinimum" in rule:
            test += f" and {value} > {float(rule['exclusiveMinimum'])!r}"
    elif kind == "integer":
        test = f"type({value}) is int and -MAX <= {value} <= MAX"
        if "minimum" in rule:
            test += f" and {value} >= {int(rule['minimum'])!r}"
    elif kind == "string":
        test = f"isinstance({value}, str)"
    elif kind == "boolean":
        test = f"isinstance({value}, bool)"
    elif kind == "array":
        item = f"{value}_"  # a fresh name for each level of nesting
        least, most = rule.get("minItems", 0), rule.get("maxItems")
        test = (f"isinstance({value}, list) and {int(least)} <= len({value})"
                + ("" if most is None else f" <= {int(most)}")
                + f" and all({_test(rule['items'], item, namespace)} for {item} in {value})")
    elif kind == "object":
        name = f"OBJECT{len(namespace)}"
        namespace[name] = _object_test(rule)
        return f"{name}({value})"
    else:
        return "True"
    if enum is not None:
        name = f"ENUM{len(namespace)}"
        namespace[name] = tuple(enum)
        test = f"({test}) and {value} in {name}"
    return test


def _object_test(rule: dict[str, Any]) -> Callable[[Any], bool]:
    """Whether a value fits an object rule (a message's schema, or an object inside one): its
    required keys, no other keys than its properties, each of them fitting its property
    (type, enum, integer minimum, number lower bound, array length; not a string's pattern:
    run ids are compared where they are read), written out as one function, a line per field,
    as columns.payloads_of does for its dict displays.  Stricter than JSON Schema on two points:
    an integer is never a float (JSON ``1.0``), and a number's magnitude is at most
    limits.MAX_WIRE_NUMBER."""
    properties = rule["properties"]
    required = frozenset(rule.get("required", ()))
    namespace: dict[str, Any] = {"MAX": MAX_WIRE_NUMBER, "REQUIRED": required, "KNOWN": frozenset(properties),
                                 "ABSENT": _ABSENT}
    lines = ["def fits(m):",
             "    if not isinstance(m, dict) or not REQUIRED <= m.keys() or not m.keys() <= KNOWN:",
             "        return False"]
    for name, rule_of in properties.items():
        if not name.isidentifier():
            raise ValueError(f"schema property {name!r} is not an identifier")
        test = _test(rule_of, "v", namespace)
        if name in required:
            lines += [f"    v = m[{name!r}]", f"    if not ({test}):", "        return False"]
        else:
            lines += [f"    v = m.get({name!r}, ABSENT)", f"    if v is not ABSENT and not ({test}):",
                      "        return False"]
    lines.append("    return True")
    exec("\n".join(lines), namespace)  # made of the schema's identifiers (checked) and its rules' numbers
    return namespace["fits"]


@functools.cache
def _fast_check(kind: str) -> Callable[[Any], bool]:
    """The hot path of check() for ``kind``."""
    return _object_test(json.loads(schema_bytes(kind)))


def prepare() -> None:
    """Write out every kind's check now (:func:`_fast_check`: a schema read and a function
    compiled, about 0.3 ms a kind), so that a service's first frames do not pay for it."""
    for kind in KINDS:
        _fast_check(kind)


def check(kind: str, payload: Any) -> dict[str, Any]:
    """Validate a message on the hot path: the schema's keys, types, enums and bounds are
    checked in plain Python (_object_test); only a message that fails is run through the full
    JSON Schema validator, for its one-line error.  Returns the payload."""
    if not _fast_check(kind)(payload):
        if not isinstance(payload, dict):
            raise MessageError(f"{kind} message: expected a JSON object")
        number = bad_number(payload)
        if number is not None:
            raise MessageError(f"{kind} message: {number}: not a finite number of magnitude <= {MAX_WIRE_NUMBER:g}")
        validate(kind, payload)
        raise MessageError(f"{kind} message: does not match its schema")
    return payload
