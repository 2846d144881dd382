"""The protocol table (protocol/spec.py) and what derives from it."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from flowform_protocol import codec, spec, topics
from flowform_protocol.messages import BY_KIND, INDEX_FIELDS, Command, Pose

ROOT = Path(__file__).resolve().parents[1]


def test_input_and_output_frames_follow_the_cascade():
    """The leader gets its own pose (and the moving obstacles' poses); follower i its bearing and
    robot i-1's command of the tick before; every robot its own range-sensor reading; no robot
    gets another robot's pose."""
    near = [topics.topic("proximity", i) for i in range(1, 8)]
    assert topics.inputs_of(1) == ((topics.pose(1), 0), (near[0], 0))
    assert topics.inputs_of(1, (0, 3)) == ((topics.pose(1), 0), ("/obstacle/0/pose", 0), ("/obstacle/3/pose", 0),
                                          (near[0], 0))
    for i in (2, 3, 7):
        assert topics.inputs_of(i) == ((topics.FORMATION, 0), (near[i - 1], 0), (topics.bearing(i), 0),
                                       (topics.cmd(i - 1), -1))
        assert topics.inputs_of(i, (0, 3)) == topics.inputs_of(i)
    assert topics.outputs_of(1) == (topics.cmd(1), topics.PLAN)
    assert topics.outputs_of(5) == (topics.cmd(5), topics.estimate(5))
    assert topics.expected_outputs(1, 0) == (topics.cmd(1), topics.PLAN)
    assert topics.expected_outputs(1, 1) == (topics.cmd(1),)
    assert topics.world_outputs(3) == [topics.CLOCK, topics.FORMATION, topics.pose(1), topics.pose(2), topics.pose(3),
                                       *near[:3], topics.bearing(2), topics.bearing(3), topics.EVENTS]
    assert not topics.every_tick(near[0]) and topics.every_tick(topics.bearing(2))


@pytest.mark.parametrize(("n", "moving"), [(1, ()), (2, (1,)), (3, ()), (10, (0, 2))])
def test_channels_are_the_table_rows_in_order_and_parse_back(n, moving):
    channels = topics.channel_topics(n, moving)
    assert len(channels) == 2 + n + len(moving) + n + (n - 1) + n + (n - 1) + 2
    kinds = [kind for _, kind in channels]
    assert kinds == sorted(kinds, key=spec.KINDS.index)  # rows in table order, robots within a row
    for name, kind in channels:
        assert topics.kind_of(name) == kind
        robot = topics.robot_of(name)
        assert (robot is None) == (kind in ("clock", "formation", "event"))
        assert kind != "obstacle_pose" or robot in moving
        if robot is not None and kind != "plan":
            assert topics.topic(kind, robot) == name
    with pytest.raises(ValueError, match="unknown topic"):
        topics.kind_of("/robot/2/pos")


def test_every_kind_has_a_schema_and_a_typed_class_with_its_fields_in_order():
    """The payload's key order is the schema's property order (the encoded bytes depend on it);
    the required properties are exactly the fields without a default."""
    assert set(BY_KIND) == set(spec.KINDS)
    for kind, cls in BY_KIND.items():
        schema = json.loads(codec.schema_bytes(kind))
        fields = [f for f in dataclasses.fields(cls) if f.name not in INDEX_FIELDS]
        assert [f.name for f in fields] == list(schema["properties"]), kind
        assert [f.name for f in fields if f.default is dataclasses.MISSING] == schema["required"], kind


def test_typed_messages_give_schema_valid_records():
    topic, payload = Pose(2, "r-1", 3, 0.03, 1.0, -2.0, 0.5).record()
    assert topic == "/robot/2/pose"
    assert list(payload) == ["run_id", "tick", "t", "x", "y", "theta"]
    codec.validate("pose", payload)
    follower = Command(3, "r-1", 4, 0.5, -0.1).record()
    assert follower == ("/robot/3/cmd", {"run_id": "r-1", "tick": 4, "v": 0.5, "omega": -0.1})
    codec.validate("cmd", Command(1, "r-1", 4, 0.5, -0.1, "running", 0.9).record()[1])


def test_protocol_readme_holds_the_table_derived_from_the_spec():
    text = (ROOT / "protocol" / "README.md").read_text()
    table = spec.markdown_table()
    assert table in text, "protocol/README.md: regenerate the topic table from spec.markdown_table()"
    assert re.search(r"^\| topic \|", text, re.M)
