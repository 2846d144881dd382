"""Columns records on the bus (protocol/frames.py): a table of one per-robot kind as one
record of a frame, checked as the records it stands for would be."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from flowform_protocol import codec, columns, frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.nodes import FollowerGroupNode, LeaderNode, WorldNode, input_frame
from flowform_protocol.recording import RecordingWriter, read_recording
from flowform_services.logger import LogStream
from flowform_services.world import WorldService, _check_group
from tests.conftest import paper_scenario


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
    assert frame.count(b"\n") == 2  # the record is one line: base64 holds no newline
    (_, _, clock), (topic, raw, got) = frames.decode_checked(frame)
    assert clock["tick"] == 4 and topic == topics.spec_columns_topic(kind)
    assert raw == table.encode() and got.encode() == raw  # the recorded bytes, as made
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
        assert columns.concat(parts).encode() == table.encode()
        assert table.take(cut).records() == [table.records()[r] for r in cut]
    lead = columns.table_of("cmd", [(1, {"run_id": "r", "tick": 4, "v": 0.1, "omega": 0.2, "status": "running",
                                         "flow_speed": 0.5})])
    group = _cmd_table(rng, [2, 3, 4], leader=False)
    merged = columns.concat([group, lead])
    assert merged.robots == [1, 2, 3, 4]
    assert merged.records() == lead.records() + group.records()
    with pytest.raises(ValueError, match="share a robot"):
        columns.concat([group, group])


def test_rows_cut_from_a_tables_bytes_are_the_bytes_of_those_rows_encoded():
    rng = np.random.default_rng(4)
    plain = columns.Table("bearing", list(range(2, 60)), {"run_id": "r", "tick": 2},
                          [("phi", rng.normal(size=58)), ("alpha", rng.normal(size=58)), ("leader", {})])
    for table in (plain, _estimate_table(rng, list(range(2, 60))), _cmd_table(rng, list(range(1, 60)))):
        data = table.encode()
        for _ in range(10):
            rows = sorted(rng.choice(len(table.robots), size=int(rng.integers(1, 20)), replace=False).tolist())
            assert table.encode_rows(rows, data) == table.take(rows).encode()


def _record(table_bytes: bytes, kind: str = "cmd") -> frames.Record:
    return topics.spec_columns_topic(kind), base64.b64encode(table_bytes)


def _bad_cases() -> list[tuple[list[frames.Record], str]]:
    rng = np.random.default_rng(1)
    good = _cmd_table(rng, [2, 3, 4], leader=False).encode()
    first, second, block = good.split(b"\n", 2)
    nan, count = bytearray(block), len(block) // 8  # byte-shuffled: byte b of every double, then b + 1
    nan[7 * count], nan[6 * count] = 0x7F, 0xFF  # the first double's sign and exponent bytes: NaN
    wrong_field = second.replace(b'"omega":null', b'"spin":null')
    wrong_status = second.replace(b'"omega":null', b'"omega":null,"status":5')
    json_cmd = (topics.cmd(3), codec.encode({"run_id": "r", "tick": 4, "v": 0.1, "omega": 0.2}))
    return [
        ([(topics.COMMANDS, b"not base64!")], "/robot/\\*/cmd: not base64"),
        ([_record(good[:-8])], "float block holds"),
        ([_record(b"\n".join([first, second, bytes(nan)]))], "NaN or infinite"),
        ([_record(b"\n".join([first, wrong_field, block]))], "cmd message"),
        ([_record(b"\n".join([first, wrong_status, block]))], "cmd message"),
        ([_record(good), _record(good)], "/robot/\\*/cmd: a robot's message twice in one frame"),
        ([_record(good), json_cmd], "/robot/3/cmd twice in one frame"),
        ([_record(columns.encode([]))], "no records"),
        ([_record(good, "estimate")], "estimate message"),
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
    writer.write_tick(0, [], {topics.COMMANDS: whole.encode()})
    writer.close()
    assert read_recording(tmp_path / "parts.mcap").messages == read_recording(in_process).messages
    assert (tmp_path / "parts.mcap").read_bytes() == in_process.read_bytes()


def test_a_refused_shape_is_refused_every_time():
    rng = np.random.default_rng(2)
    first, second, block = _cmd_table(rng, [2, 3], leader=False).encode().split(b"\n", 2)
    bad = b"\n".join([first, second.replace(b'"omega":null', b'"omega":null,"status":7'), block])
    shapes: dict = {}
    for _ in range(2):  # a cached shape would let the second one through unchecked
        with pytest.raises(MessageError, match="cmd message"):
            columns.decode_table(bad, "cmd", range(1, 10), shapes)


def test_a_field_that_is_floats_on_some_records_and_not_on_others_is_refused():
    mixed = columns.encode([(2, {"run_id": "r", "tick": 1, "v": 0.5, "omega": 0.1}),
                            (3, {"run_id": "r", "tick": 1, "v": 1, "omega": 0.1})])  # an int: a constant
    with pytest.raises(MessageError, match="'v' is floats on some records and not on others"):
        columns.decode_table(mixed, "cmd", range(1, 10))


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
        sent.append(WorldService._rows_record(bearings, frames.columns_record(bearings)[1], by_tables.robots))
        if last_commands is not None:
            sent.append(WorldService._rows_record(last_commands, frames.columns_record(last_commands)[1], [2, 3, 4]))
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
