"""codec.check's hot path against the full JSON Schema validation of every message kind."""

from __future__ import annotations

import json
from typing import Any

import pytest

from flowform.limits import MAX_WIRE_NUMBER
from flowform_protocol import codec, spec
from flowform_protocol.codec import MessageError


def valid(rule: dict[str, Any]) -> Any:
    """A value that fits a schema property."""
    if "enum" in rule:
        return rule["enum"][0]
    kind = rule.get("type")
    if kind == "number":
        return 0.5 + rule.get("exclusiveMinimum", 0)
    if kind == "integer":
        return rule.get("minimum", 0) + 1
    if kind == "string":
        return "r-1"
    if kind == "boolean":
        return True
    if kind == "array":
        return [valid(rule["items"]) for _ in range(max(1, rule.get("minItems", 0)))]
    if kind == "object":
        return {name: valid(sub) for name, sub in rule["properties"].items()}
    raise AssertionError(f"no sample for {rule}")


CANDIDATES = [0, 1, -1, 2, 0.0, -0.5, 3.25, 1e300, True, False, None, "x", "running", [], [0.5], [[0.5, 0.5]],
              [0.5] * 9, [1, 2], {}, {"a": 1}]


def fully_valid(kind: str, payload: Any) -> bool:
    try:
        codec.validate(kind, payload)
    except MessageError:
        return False
    return True


@pytest.mark.parametrize("kind", sorted(spec.KINDS))
def test_the_hot_path_accepts_exactly_what_the_schema_accepts(kind):
    schema = json.loads(codec.schema_bytes(kind))
    base = {name: valid(rule) for name, rule in schema["properties"].items()}
    assert codec.check(kind, dict(base)) == base
    cases = [{k: v for k, v in base.items() if k != name} for name in base]  # one key missing
    cases.append({**base, "unknown": 1.0})
    for name in base:
        if name != "run_id":  # its pattern is not checked on the hot path (run ids are compared)
            cases += [{**base, name: value} for value in CANDIDATES]
    for payload in cases:
        expected = fully_valid(kind, payload)
        # stricter than the schema on purpose: a number above the wire's limit, and a float
        # (JSON 1.0) where an integer belongs, which JSON Schema takes for an integer
        huge = any(isinstance(v, float) and abs(v) > MAX_WIRE_NUMBER for v in payload.values())
        huge |= any(isinstance(v, float) and schema["properties"].get(k, {}).get("type") == "integer"
                    for k, v in payload.items())
        try:
            codec.check(kind, payload)
            taken = True
        except MessageError as exc:
            taken = False
            assert "\n" not in str(exc) and str(exc).startswith(f"{kind} message: ")
        assert taken == (expected and not huge), (kind, payload)


def test_prepare_writes_out_every_kinds_check_before_the_first_frame():
    """A service calls codec.prepare before it says it is alive (Bus.declare_alive): the first
    message of each kind then builds nothing."""
    from flowform_protocol import codec
    from flowform_protocol.spec import KINDS

    codec._fast_check.cache_clear()
    codec.prepare()
    built = codec._fast_check.cache_info().currsize
    assert built == len(KINDS) == len(set(KINDS))
    codec.check("clock", {"run_id": "r", "tick": 0, "t": 0.0})
    assert codec._fast_check.cache_info().misses == built  # the check of a clock was already made
