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
from importlib import resources
from typing import Any

import jsonschema

from flowform.limits import MAX_WIRE_NUMBER

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


class MessageError(ValueError):
    """A message that is not valid JSON or does not match its schema (one line)."""


#: json.dumps with these options builds a new encoder each call; every message is encoded,
#: so one encoder (the same options, the same bytes) is kept.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode(payload: dict[str, Any]) -> bytes:
    """The message's bytes; MessageError naming the field if a number is NaN or infinite."""
    try:
        return _ENCODER.encode(payload).encode()
    except ValueError:  # "Out of range float values are not JSON compliant"
        raise MessageError(f"{bad_number(payload) or 'a number'} is not finite: not sent") from None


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


def decode(data: bytes) -> dict[str, Any]:
    try:
        value = json.loads(data, parse_constant=no_constant)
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


@functools.cache
def schema_bytes(kind: str) -> bytes:
    """The JSON Schema of a message kind, as shipped in protocol/schemas/."""
    return resources.files("flowform_protocol").joinpath("schemas", f"{kind}.schema.json").read_bytes()


@functools.cache
def _validator(kind: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(json.loads(schema_bytes(kind)))


def validate(kind: str, payload: dict[str, Any]) -> None:
    """Full JSON Schema validation; raise :class:`MessageError` naming the first bad field."""
    error = jsonschema.exceptions.best_match(_validator(kind).iter_errors(payload))
    if error is not None:
        where = ".".join(str(p) for p in error.absolute_path) or "(message)"
        raise MessageError(f"{kind} message: {where}: {error.message}")


@functools.cache
def _fast_rules(kind: str) -> tuple[frozenset[str], dict[str, Any]]:
    schema = json.loads(schema_bytes(kind))
    return frozenset(schema["required"]), schema["properties"]


def _fits(value: Any, rule: dict[str, Any]) -> bool:
    kind = rule.get("type")
    if kind == "number":
        ok = _number_ok(value)
    elif kind == "integer":
        ok = type(value) is int and _number_ok(value) and value >= rule.get("minimum", value)
    elif kind == "string":
        ok = isinstance(value, str)
    elif kind == "array":
        ok = (isinstance(value, list) and rule.get("minItems", 0) <= len(value) <= rule.get("maxItems", len(value))
              and all(_fits(v, rule["items"]) for v in value))
    else:
        ok = True
    return ok and ("enum" not in rule or value in rule["enum"])


def check(kind: str, payload: Any) -> dict[str, Any]:
    """Validate a message on the hot path: the schemas' required keys, known keys, types and
    enums are checked in plain Python; only a message that fails is run through the full
    JSON Schema validator, for its one-line error.  Returns the payload."""
    required, properties = _fast_rules(kind)
    if (not isinstance(payload, dict) or not required <= payload.keys()
            or not all(k in properties and _fits(v, properties[k]) for k, v in payload.items())):
        if not isinstance(payload, dict):
            raise MessageError(f"{kind} message: expected a JSON object")
        number = bad_number(payload)
        if number is not None:
            raise MessageError(f"{kind} message: {number}: not a finite number of magnitude <= {MAX_WIRE_NUMBER:g}")
        validate(kind, payload)
        raise MessageError(f"{kind} message: does not match its schema")
    return payload
