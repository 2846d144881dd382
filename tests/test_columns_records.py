"""Packed records on the bus (protocol/frames.py): a table of one per-robot kind as one
record of a frame (a packed protobuf message, protocol/packed.py), checked as the records it
stands for would be."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from conftest import paper_scenario

from flowform_protocol import codec, columns, frames, packed, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.nodes import FollowerGroupNode, LeaderNode, WorldNode, input_frame
from flowform_protocol.recording import RecordingWriter, read_recording
from flowform_services.logger import LogStream
from flowform_services.world import WorldService, _check_group


def _cmd_table(rng: np.random.Generator, robots: list[int], tick: int = 4, leader: bool = True) -> columns.Table:
    m = len(robots)
    flow = np.full(m, np.nan)
    status = {}
    if leader and robots[0] == 1:
        flow[0], status = 0.7, {0: "running"}
    safety = {r: True for r in range(m) if rng.random() < 0.3}
    return columns.Table("cmd", robots, {"run_id": "r", "tick": tick},
                         [("v", rng.normal(size=m)), ("omega", rng.normal(size=m)), ("status", status),
                          ("flow_speed", flow), ("safety", safety)], ("flow_speed",))


def _estimate_table(rng: np.random.Generator, robots: list[int], tick: int = 4) -> columns.Table:
    m = len(robots)
    excitation = np.where(rng.random(m) < 0.5, rng.normal(size=m), np.nan)
    return columns.Table("estimate", robots, {"run_id": "r", "tick": tick},
                         [("rho", rng.normal(size=m)), ("phi", rng.normal(size=m)), ("alpha", rng.normal(size=m)),
                          ("covariance", rng.normal(size=(m, 9))), ("observability", rng.random(m)),
                          ("excitation", excitation)], ("excitation",))


def _bearing_table(rng: np.random.Generator, robots: list[int], tick: int = 4) -> columns.Table:
    m = len(robots)
    relinked = {r: robots[r] - 2 for r in range(m) if robots[r] > 2 and rng.random() < 0.3}
    return columns.Table("bearing", robots, {"run_id": "r", "tick": tick},
                         [("phi", rng.normal(size=m)), ("alpha", rng.normal(size=m)), ("leader", relinked)])


MAKERS = {"cmd": _cmd_table, "estimate": _estimate_table, "bearing": _bearing_table}


@pytest.mark.parametrize("seed", range(30))
def test_a_table_crosses_the_bus_as_one_record_with_every_bit_and_field(seed):
    rng = np.random.default_rng(seed)
    kind = ["cmd", "estimate", "bearing"][seed % 3]
    robots = sorted(rng.choice(np.arange(2 if kind != "cmd" else 1, 40), size=int(rng.integers(1, 20)),
                               replace=False).tolist())
    table = MAKERS[kind](rng, robots)
    frame = frames.encode([(topics.CLOCK, codec.encode({"run_id": "r", "tick": 4, "t": 0.04})),
                           frames.columns_record(table)])
    # protobuf's own parser reads the frame and the packed message with the published schema
    frame_class, message_class = _classes("flowform.Frame"), _classes(packed.schema_name(kind))
    parsed = frame_class.FromString(frame)
    assert [r.topic for r in parsed.records] == [topics.CLOCK, topics.spec_columns_topic(kind)]
    theirs = message_class.FromString(parsed.records[1].data)
    assert list(theirs.robot) == robots and theirs.tick == 4 and theirs.run_id == "r"
    first = table.fields[0]
    assert np.array_equal(np.array(getattr(theirs, first[0])), np.asarray(first[1]).ravel())
    (_, _, clock), (topic, raw, got) = frames.decode_checked(frame)
    assert clock["tick"] == 4 and topic == topics.spec_columns_topic(kind)
    assert raw == packed.encode(table) and packed.encode(got) == raw  # the recorded bytes, as made
    assert got.records() == table.records()  # each robot's message, value for value and key for key
    assert frames.messages_of([(topic, raw, got)]) == table.records()
    assert frames.tick_of(frames.columns_record(table)) == 4


def test_take_and_concat_give_the_records_of_their_parts():
    rng = np.random.default_rng(3)
    for kind, first in (("cmd", 1), ("estimate", 2), ("bearing", 2)):
        table = MAKERS[kind](rng, list(range(first, first + 30)))
        cut = sorted(rng.choice(30, size=12, replace=False).tolist())
        rest = [r for r in range(30) if r not in cut]
        parts = [table.take(rest), table.take(cut)]  # out of robot order: concat sorts them
        assert packed.encode(columns.concat(parts)) == packed.encode(table)
        assert table.take(cut).records() == [table.records()[r] for r in cut]
    lead = columns.table_of("cmd", [(1, {"run_id": "r", "tick": 4, "v": 0.1, "omega": 0.2, "status": "running",
                                         "flow_speed": 0.5})])
    group = _cmd_table(rng, [2, 3, 4], leader=False)
    merged = columns.concat([group, lead])
    assert merged.robots == [1, 2, 3, 4]
    assert merged.records() == lead.records() + group.records()
    with pytest.raises(ValueError, match="share a robot"):
        columns.concat([group, group])


def _classes(name: str):
    """The message class of ``name`` built by protobuf from the published FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(packed.file_descriptor_set()).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _record(table_bytes: bytes, kind: str = "cmd") -> frames.Record:
    return topics.spec_columns_topic(kind), table_bytes


def _bad_cases() -> list[tuple[list[frames.Record], str]]:
    rng = np.random.default_rng(1)
    table = _cmd_table(rng, [2, 3, 4], leader=False)
    good = packed.encode(table)
    v = table.column("v").astype("<f8").tobytes()
    nan = good.replace(v[:8], struct.pack("<d", float("nan")), 1)
    flying = columns.Table("cmd", [2, 3], {"run_id": "r", "tick": 4},
                           [("v", np.zeros(2)), ("omega", np.zeros(2)), ("status", {0: "flying"})])
    json_cmd = (topics.cmd(3), codec.encode({"run_id": "r", "tick": 4, "v": 0.1, "omega": 0.2}))
    return [
        ([_record(b"\x07not protobuf")], "/robot/\\*/cmd: a field number 0"),
        ([_record(good[:-3])], "cut off"),
        ([_record(nan)], "'v': a float is NaN or infinite"),
        ([_record(good + packed.tag(15, 0) + b"\x01")], "flowform.Commands has no field 15"),
        ([_record(good + packed.length_delimited(4, struct.pack("<d", 1.0)))], "'v' holds 4 values for 3 robots"),
        ([_record(packed.encode(flying))], "cmd message"),
        ([_record(good), _record(good)], "/robot/\\*/cmd: a robot's message twice in one frame"),
        ([_record(good), json_cmd], "/robot/3/cmd twice in one frame"),
        ([_record(packed.encode(columns.Table("cmd", [], {"run_id": "r", "tick": 4}, [])))], "no records"),
        ([_record(good, "estimate")], "estimate|field"),
    ]


@pytest.mark.parametrize(("records", "names"), _bad_cases())
def test_a_columns_record_that_cannot_be_a_participants_is_refused_with_its_cause(records, names):
    with pytest.raises(MessageError, match=names):
        frames.decode_checked(frames.encode(records))


def test_a_kind_may_come_in_several_columns_records_of_different_robots():
    rng = np.random.default_rng(6)
    table = _cmd_table(rng, list(range(1, 11)))
    parts = [table.take(list(range(0, 4))), table.take(list(range(4, 10)))]
    checked = frames.decode_checked(frames.encode([frames.columns_record(t) for t in parts]))
    assert [t.robots for _, _, t in checked] == [[1, 2, 3, 4], [5, 6, 7, 8, 9, 10]]
    assert frames.messages_of(checked) == table.records()


def test_the_recording_gets_one_columns_message_of_a_kind_given_in_parts(tmp_path):
    """world/log over the bus: each group's commands as it sent them and the leader's as its
    own record; the recording holds the message the in-process runner writes."""
    scenario = paper_scenario(duration=1.0).with_overrides(followers=9)
    rng = np.random.default_rng(7)
    whole = _cmd_table(rng, list(range(1, 11)), tick=0)
    lead, *_ = whole.records()
    groups = [whole.take([1, 2, 3, 4]), whole.take([5, 6, 7, 8, 9])]
    writer = RecordingWriter(tmp_path / "parts.mcap", scenario.to_dict(), "r")
    records = [(lead[0], codec.encode(lead[1]))] + [frames.columns_record(g) for g in reversed(groups)]
    writer.write_encoded(0, frames.decode_checked(frames.encode(records)))
    with pytest.raises(ValueError, match="share a robot"):
        writer.write_encoded(1, frames.check([frames.columns_record(whole.take([0, 1]))])
                             + frames.check([frames.columns_record(whole.take([1, 2]))]))
    writer.close()
    in_process = tmp_path / "whole.mcap"
    writer = RecordingWriter(in_process, scenario.to_dict(), "r")
    writer.write_tick(0, [], {topics.COMMANDS: packed.encode(whole)})
    writer.close()
    assert read_recording(tmp_path / "parts.mcap").messages == read_recording(in_process).messages
    assert (tmp_path / "parts.mcap").read_bytes() == in_process.read_bytes()


def test_a_legacy_field_that_is_floats_on_some_records_and_not_on_others_is_refused():
    mixed = columns.encode([(2, {"run_id": "r", "tick": 1, "v": 0.5, "omega": 0.1}),
                            (3, {"run_id": "r", "tick": 1, "v": 1, "omega": 0.1})])  # an int: a constant
    with pytest.raises(MessageError, match="'v' is a number given as a constant"):
        columns.decode_table(mixed, "cmd", range(1, 10))
    constant = columns.encode([(2, {"run_id": "r", "tick": 1, "v": 0.5, "omega": 0}),
                               (3, {"run_id": "r", "tick": 1, "v": 0.7, "omega": 0})])  # omega on every record
    with pytest.raises(MessageError, match="'omega' is a number given as a constant"):
        columns.decode_table(constant, "cmd", range(1, 10))


def _checked(*tables: columns.Table) -> list[frames.Checked]:
    return frames.decode_checked(frames.encode([frames.columns_record(t) for t in tables]))


def test_the_world_takes_a_groups_two_tables_and_refuses_what_its_members_did_not_send():
    rng = np.random.default_rng(5)
    members = [5, 6, 7]
    command, estimate = _check_group(_checked(_cmd_table(rng, members, leader=False),
                                              _estimate_table(rng, members)), members, 4, "r")
    assert command.robots == members and estimate.robots == members
    json_cmd = [(topics.cmd(5), codec.encode({"run_id": "r", "tick": 4, "v": 0.1, "omega": 0.2}))]
    cases = [
        (frames.decode_checked(frames.encode(json_cmd)), "not an output of the group 5-7"),
        (_checked(_estimate_table(rng, members)), "no /robot/\\*/cmd in the frame"),
        (_checked(_cmd_table(rng, [5, 6], leader=False)), "commands of robots \\[5, 6\\], expected \\[5, 6, 7\\]"),
        (_checked(_cmd_table(rng, members, leader=False), _estimate_table(rng, [5, 8])), "outside the group"),
        (_checked(_cmd_table(rng, members, tick=3, leader=False)), "tick 3, expected 4"),
        (_checked(_bearing_table(rng, members)), "not an output of the group"),
    ]
    for checked, names in cases:
        with pytest.raises(MessageError, match=names):
            _check_group(checked, members, 4, "r")
    theirs = _cmd_table(rng, members, leader=False)
    other = columns.Table("cmd", members, {"run_id": "x", "tick": 4}, theirs.fields, theirs.optional)
    with pytest.raises(MessageError, match="run id 'x', expected 'r'"):
        _check_group(_checked(other), members, 4, "r")


def test_a_group_steps_the_same_from_its_columns_records_as_from_its_members_records():
    """What the world sends a group (its members' bearings and their leaders' last commands,
    as columns records cut from world/log's) gives the outputs its members' own records give,
    tick after tick."""
    scenario = paper_scenario(duration=1.0).with_overrides(followers=6)
    world = WorldNode(scenario, "r")
    leader = LeaderNode(scenario, "r")
    by_records, by_tables = (FollowerGroupNode(scenario, "r", [3, 4, 5]) for _ in range(2))
    others = [FollowerGroupNode(scenario, "r", [2]), FollowerGroupNode(scenario, "r", [6, 7])]
    previous: dict = {}
    last_commands = None
    for _ in range(40):
        k = world.tick
        messages, poses, bearings = world.start_tick_tables()
        current = {**dict(messages), **dict(poses.records()), **dict(bearings.records())}
        lead = leader.on_inputs(input_frame(1, current, previous))
        records = {}
        for i in by_records.robots:
            records.update(input_frame(i, current, previous))
        out_records = by_records.on_inputs(records)
        sent = [frames.record(topic, payload) for topic, payload in messages]
        sent.append(WorldService._rows_record(bearings, frames.columns_data(bearings), by_tables.robots))
        if last_commands is not None:
            sent.append(WorldService._rows_record(last_commands, frames.columns_data(last_commands), [2, 3, 4]))
        got = {topic: payload for topic, _, payload in frames.decode_checked(frames.encode(sent))}
        assert got[topics.BEARINGS].robots == by_tables.robots
        (_, cmd_table), (_, est_table) = by_tables.on_inputs(got)
        assert cmd_table.records() + est_table.records() == sorted(out_records, key=lambda r: "est" in r[0])
        rest = [m for group in others
                for part in group.on_frames([input_frame(i, current, previous) for i in group.robots]) for m in part]
        sent = dict(lead) | dict(out_records) | dict(rest)
        commands = {i: sent[topics.cmd(i)] for i in range(1, scenario.n_robots + 1)}
        last_commands = columns.table_of("cmd", sorted(commands.items()))
        previous = sent
        world.finish_tick(commands)
        assert world.tick == k + 1


def test_the_logger_refuses_a_columns_record_of_robots_the_run_has_not(tmp_path):
    scenario = paper_scenario(duration=1.0)
    world = WorldNode(scenario, "r")
    messages, poses, bearings = world.start_tick_tables()
    writer = RecordingWriter(tmp_path / "log.mcap", scenario.to_dict(), "r")
    log = LogStream(writer, None, "r", scenario.tc)
    own = [(topic, codec.encode(payload)) for topic, payload in messages]
    rng = np.random.default_rng(0)
    foreign = _bearing_table(rng, [2, 3, 9], tick=0)
    json_foreign = (topics.pose(9), codec.encode({**poses.row(0), "x": 2.0}))
    pose_twice = [frames.columns_record(poses), (topics.pose(1), codec.encode(poses.row(0)))]
    for bad in ([frames.columns_record(foreign)], [json_foreign], pose_twice):
        log.add(frames.encode(own + bad))  # refused, each with its cause: never a crash
    assert log.next_tick == 0 and log.rejects.total == 3
    log.add(frames.encode(own + [frames.columns_record(poses), frames.columns_record(bearings)]))
    assert log.next_tick == 1
    writer.close()
    rec = read_recording(tmp_path / "log.mcap")
    assert [m["x"] for m in (rec.messages[topics.pose(i)][0] for i in range(1, 4))] == poses.column("x").tolist()


# -- what a hostile or careless peer can send (each of these once crashed, leaked or passed) --

def test_a_number_given_as_an_integer_by_a_lone_robot_merges_as_its_float():
    lead = columns.table_of("cmd", [(1, {"run_id": "r", "tick": 4, "v": 0, "omega": 1, "status": "running"})])
    assert lead.records() == [(topics.cmd(1), {"run_id": "r", "tick": 4, "v": 0.0, "omega": 1.0, "status": "running"})]
    assert type(lead.records()[0][1]["v"]) is float
    estimate = columns.table_of("estimate", [(2, {"run_id": "r", "tick": 4, "rho": 2, "phi": 0.5, "alpha": 0.0,
                                                  "covariance": [1, 0, 0, 0, 1, 0, 0, 0, 1], "observability": 0})])
    group = _estimate_table(np.random.default_rng(8), [3, 4])
    assert columns.concat([estimate, group]).robots == [2, 3, 4]


def test_a_group_frame_with_a_kind_twice_is_refused_even_for_other_robots():
    rng = np.random.default_rng(9)
    members = [5, 6, 7]
    smuggled = _checked(_cmd_table(rng, members, leader=False), _estimate_table(rng, [9]),
                        _estimate_table(rng, members))
    with pytest.raises(MessageError, match="/robot/\\*/estimate twice in one frame"):
        _check_group(smuggled, members, 4, "r")


def test_a_float_beyond_the_wire_limit_is_refused_as_on_json():
    rng = np.random.default_rng(10)
    table = _cmd_table(rng, [2, 3], leader=False)
    big = columns.Table("cmd", table.robots, table.common, [("v", np.array([0.1, 1e300]))] + table.fields[1:],
                        table.optional)
    with pytest.raises(MessageError, match="magnitude above"):
        frames.decode_checked(frames.encode([frames.columns_record(big)]))


def test_a_refused_legacy_columns_message_leaves_no_shape_behind():
    rng = np.random.default_rng(11)
    first, second, block = _cmd_table(rng, [2, 3], leader=False).encode_legacy().split(b"\n", 2)
    shapes: dict = {}
    for bad in (b"\n".join([first, second, block[:-8]]), b"\n".join([first, second, b"\xff" * len(block)])):
        with pytest.raises(MessageError):
            columns.decode_table(bad, "cmd", range(1, 10), shapes)
    assert shapes == {}
    columns.decode_table(b"\n".join([first, second, block]), "cmd", range(1, 10), shapes)
    assert len(shapes) == 1


def test_a_group_refuses_commands_of_robots_the_run_has_not():
    scenario = paper_scenario(duration=1.0).with_overrides(followers=4)
    group = FollowerGroupNode(scenario, "r", [2, 3])
    rng = np.random.default_rng(12)
    bearings = _bearing_table(rng, [2, 3], tick=5)
    huge = _cmd_table(rng, [1, 2**31 - 1], tick=4)
    with pytest.raises(MessageError, match=r"outside 1\.\.5"):
        group.on_inputs({topics.BEARINGS: bearings, topics.COMMANDS: huge})


def _world(scenario) -> WorldService:
    """A world service's tick state without a bus (its bookkeeping only)."""
    world = WorldService.__new__(WorldService)
    world.n, world.node, world.scenario = scenario.n_robots, WorldNode(scenario, "r"), scenario
    world.partial, world.partial_tick, world.partial_columns, world.partial_groups = [], -1, [], []
    world.group_outputs, world.single_commands = [], {}
    return world


def test_the_world_integrates_no_command_of_a_robot_lost_after_it_answered_nor_a_false_safety_flag():
    scenario = paper_scenario(duration=1.0).with_overrides(followers=4)
    world = _world(scenario)
    world.node.start_tick_tables()
    world.single_commands = {1: {"run_id": "r", "tick": 0, "v": 0.3, "omega": 0.1, "status": "running"},
                             2: {"run_id": "r", "tick": 0, "v": 0.2, "omega": 0.0, "safety": True}}
    group = columns.Table("cmd", [3, 4, 5], {"run_id": "r", "tick": 0},
                          [("v", np.array([0.1, 0.2, 0.3])), ("omega", np.zeros(3)), ("safety", {0: False, 2: True})])
    world.group_outputs = [(group, None)]
    world.node.lose(2, "its process died after its frame came")
    vw, overridden, status = world._commands()
    assert vw[:, 0].tolist() == [0.3, 0.0, 0.1, 0.2, 0.3] and overridden == {5} and status.value == "running"


def test_a_tick_whose_tables_cannot_be_sent_leaves_the_last_ticks_frame_as_it_was():
    scenario = paper_scenario(duration=1.0)
    world = _world(scenario)
    _, poses, bearings = world.node.start_tick_tables()
    world._start_partial(6, [], [poses, bearings])
    bad = columns.Table("pose", poses.robots, {"run_id": "r", "tick": 7},
                        [(name, np.full(len(poses.robots), np.inf)) for name, _ in poses.fields])
    with pytest.raises(MessageError, match=r"not JSON compliant|finite"):
        world._start_partial(7, [], [bad])
    assert world.partial_tick == 6 and [frames.tick_of(r) for r in world.partial_columns] == [0, 0]


def test_the_logger_takes_no_end_from_a_frame_it_refused(tmp_path):
    scenario = paper_scenario(duration=1.0)
    writer = RecordingWriter(tmp_path / "log.mcap", scenario.to_dict(), "r")
    log = LogStream(writer, None, "r", scenario.tc)
    end = {"run_id": "r", "tick": 0, "t": 0.0, "level": "info", "kind": "arrived", "source": "world",
           "message": "goal"}
    foreign = (topics.bearing(9), codec.encode({"run_id": "r", "tick": 0, "phi": 0.1, "alpha": 0.0}))
    log.add(frames.encode([(topics.EVENTS, codec.encode(end)), foreign]))
    assert log.rejects.total == 1 and not log.done and log.next_tick == 0
    writer.close()
