"""Packed messages (protocol/packed.py): the per-robot kinds of a tick as one protobuf message,
checked against protobuf's own parser and serializer (the ``protobuf`` package, built from the
FileDescriptorSet the recordings carry), not only against our own decoder."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from conftest import ROOT
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from flowform_protocol import columns, packed
from flowform_protocol.codec import MessageError


def _classes() -> dict[str, type]:
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(packed.file_descriptor_set()).file:
        pool.Add(file)
    return {kind: message_factory.GetMessageClass(pool.FindMessageTypeByName(packed.schema_name(kind)))
            for kind in packed.MESSAGE_OF}


CLASSES = _classes()


def _table(kind: str, rng: np.random.Generator, robots: list[int], tick: int = 3) -> columns.Table:
    """A table of ``kind`` with every optional field on some records."""
    m = len(robots)
    fields: list = []
    optional = []
    for f in packed.fields_of(kind)[3:]:
        if f.proto == "double":
            values = rng.normal(size=(m, f.width) if f.width else m) * 10.0 ** rng.integers(-3, 4)
            if f.optional:
                values[rng.random(m) < 0.5] = np.nan
                optional.append(f.name)
            fields.append((f.name, values))
        elif f.proto == "string":
            fields.append((f.name, {r: str(rng.choice(["running", "arrived", "stagnation"]))
                                    for r in range(m) if rng.random() < 0.3}))
        elif f.proto == "bool":
            fields.append((f.name, {r: True for r in range(m) if rng.random() < 0.3}))
        else:
            fields.append((f.name, {r: int(rng.integers(1, 300)) for r in range(m) if rng.random() < 0.3}))
    return columns.Table(kind, robots, {"run_id": "run-7", "tick": tick}, fields, tuple(optional))


@pytest.mark.parametrize("seed", range(20))
def test_protobufs_own_parser_reads_every_value_and_our_decoder_reads_protobufs_bytes(seed):
    rng = np.random.default_rng(seed)
    kind = list(packed.MESSAGE_OF)[seed % len(packed.MESSAGE_OF)]
    robots = sorted(rng.choice(np.arange(1, 40000), size=int(rng.integers(1, 60)), replace=False).tolist())
    table = _table(kind, rng, robots, tick=int(rng.integers(0, 1 << 40)))
    data = packed.encode(table)
    theirs = CLASSES[kind].FromString(data)
    assert theirs.run_id == "run-7" and theirs.tick == table.common["tick"] and list(theirs.robot) == robots
    m = len(robots)
    for name, values in table.fields:
        got = list(getattr(theirs, name))
        f = next(f for f in packed.fields_of(kind) if f.name == name)
        if isinstance(values, dict):  # one value per robot, the field's "none" where a record has not
            if values:
                assert got == [values.get(r, packed._NONE[f.proto]) for r in range(m)]
            else:
                assert got == []
        elif np.isnan(values).all():
            assert got == []
        else:
            assert np.array_equal(np.array(got), np.asarray(values).ravel(), equal_nan=True)
    back = packed.decode_table(theirs.SerializeToString(), kind, range(1, 40000))
    assert back.records() == table.records()  # each robot's message, key for key and value for value
    assert packed.encode(back) == data  # and the same bytes again
    # the same values written by protobuf, fields in another order and unpacked: the same records
    unpacked = b"".join(packed.tag(f.number, 1) + struct.pack("<d", v) for f in packed.fields_of(kind)[3:]
                        if f.proto == "double" and not f.optional and not f.width
                        for v in np.asarray(table.column(f.name)))
    rest = CLASSES[kind]()
    rest.CopyFrom(theirs)
    for f in packed.fields_of(kind)[3:]:
        if f.proto == "double" and not f.optional and not f.width:
            rest.ClearField(f.name)
    assert packed.decode_table(unpacked + rest.SerializeToString(), kind, range(1, 40000)).records() == \
        table.records()


def test_the_shipped_proto_file_is_the_generated_one():
    assert (ROOT / "protocol" / "schemas" / "flowform.proto").read_text() == packed.proto_source()


def test_the_descriptor_set_declares_what_the_proto_file_says():
    file = descriptor_pb2.FileDescriptorSet.FromString(packed.file_descriptor_set()).file[0]
    source = packed.proto_source()
    for message in file.message_type:
        assert f"message {message.name} {{" in source
        for field in message.field:
            label = "repeated " if field.label == field.LABEL_REPEATED else ""
            typename = {1: "double", 13: "uint32", 4: "uint64", 8: "bool", 9: "string", 12: "bytes",
                        11: field.type_name.rsplit(".", 1)[-1]}[field.type]
            assert f"  {label}{typename} {field.name} = {field.number};" in source


def test_varints_round_trip_at_every_length():
    values = np.array([0, 1, 127, 128, 300, 16383, 16384, 2**21, 2**32 - 1, 2**35 + 5, 2**63 + 9], dtype=np.uint64)
    data = packed.varints(values)
    assert data == b"".join(packed.varint(int(v)) for v in values)
    assert packed.unvarints(data).tolist() == values.tolist()


def _bad(kind: str = "cmd") -> bytes:
    rng = np.random.default_rng(0)
    table = columns.Table("cmd", [2, 3], {"run_id": "r", "tick": 1}, [("v", rng.normal(size=2)),
                                                                       ("omega", rng.normal(size=2))])
    return packed.encode(table)


@pytest.mark.parametrize(("data", "cause"), [
    (_bad()[:-2], "cut off"),
    (_bad() + b"\x0b", "wire type 3"),
    (_bad() + packed.tag(99, 0) + b"\x00", "flowform.Commands has no field 99"),
    (_bad() + packed.tag(4, 0) + b"\x00", "'v' is not a double"),
    (_bad() + packed.length_delimited(3, b"\x01"), "'robot' must be increasing"),
    (_bad() + packed.length_delimited(5, b"\x00" * 7), "packed double array of 7 bytes"),
    (_bad() + packed.length_delimited(8, b"\x02\x00"), "'safety': a bool that is not 0 or 1"),
    (_bad() + packed.length_delimited(1, b"\xff"), "'run_id' is not UTF-8"),
    (_bad().replace(packed.tag(2, 0) + b"\x01", b""), "run_id and tick: give both or neither"),
])
def test_a_message_that_does_not_match_its_schema_is_refused_naming_the_field(data, cause):
    with pytest.raises(MessageError, match=cause):
        packed.decode_table(data, "cmd", range(1, 10))


def test_the_encoder_refuses_what_no_message_holds():
    table = columns.Table("cmd", [2, 3], {"run_id": "r", "tick": 1},
                          [("v", np.array([0.1, np.inf])), ("omega", np.zeros(2))])
    with pytest.raises(ValueError, match="'v': a float is NaN or infinite"):
        packed.encode(table)
    flagged = columns.Table("cmd", [2, 3], {"run_id": "r", "tick": 1},
                            [("v", np.zeros(2)), ("omega", np.zeros(2)), ("safety", {0: False})])
    with pytest.raises(ValueError, match="'safety' holds False"):
        packed.encode(flagged)
