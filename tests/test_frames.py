"""Frames (protocol/frames.py): the bus samples that carry a tick's messages."""

from __future__ import annotations

import pytest
from conftest import paper_scenario

from flowform_protocol import codec, frames, packed, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.recording import RecordingWriter, read_recording
from flowform_services.logger import LogStream


def test_a_frame_round_trips_the_exact_message_bytes():
    event = {"run_id": "r", "tick": 3, "t": 0.03, "level": "error", "kind": "fault", "source": "world",
             "message": "two\nlines and a \\ backslash"}
    cmd = {"run_id": "r", "tick": 3, "v": 0.1 + 0.2, "omega": -1e-300}
    records = [(topics.cmd(2), codec.encode(cmd)), (topics.EVENTS, codec.encode(event))]
    frame = frames.encode(records)
    assert frames.decode(frame) == records
    assert codec.decode(frames.decode(frame)[0][1])["v"] == 0.1 + 0.2  # bit-exact float
    # protobuf's own parser reads it with the published schema (flowform.Frame)
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(packed.file_descriptor_set()).file:
        pool.Add(file)
    frame_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(frames.SCHEMA))
    assert [(r.topic, r.data) for r in frame_class.FromString(frame).records] == records
    assert frame_class(records=[{"topic": t, "data": d} for t, d in records]).SerializeToString() == frame


def _raw_record(*fields: bytes) -> bytes:
    return packed.length_delimited(1, b"".join(fields))


@pytest.mark.parametrize(("frame", "names"), [
    (frames.encode([(topics.cmd(2), b'{"tick": 1}')])[:-3], "cut off"),
    (packed.tag(2, 0) + b"\x01", "field 2 \\(wire type 0\\) is not a record"),
    (_raw_record(packed.tag(1, 0) + b"\x01"), "a record's field 1 is not its topic or its data"),
    (frames.encode([(topics.cmd(2), b"{}"), ("/robot/9/velocity", b"{}")]), "record 2: unknown topic"),
])
def test_a_malformed_frame_is_one_line_naming_the_record(frame, names):
    with pytest.raises(MessageError, match=names):
        frames.decode(frame)


def test_stream_names_and_their_robot():
    assert topics.robot_of_stream(topics.robot_output(7)) == 7
    assert topics.robot_of_stream(topics.robot_input(7)) is None
    assert topics.robot_of_stream("/robot/x/out") is None


def _tick_frame(tick: int, n: int) -> bytes:
    records = [(topics.CLOCK, codec.encode({"run_id": "r", "tick": tick, "t": tick * 0.01}))]
    records += [(topics.pose(i), codec.encode({"run_id": "r", "tick": tick, "t": tick * 0.01, "x": float(i),
                                              "y": 0.0, "theta": 0.0})) for i in range(1, n + 1)]
    return frames.encode(records)


def test_the_logger_writes_frames_as_ticks_and_refuses_one_out_of_order(tmp_path):
    scenario = paper_scenario(duration=1.0).to_dict()
    writer = RecordingWriter(tmp_path / "log.mcap", scenario, "r")
    log = LogStream(writer, None, "r")
    log.add(_tick_frame(0, writer.n))
    log.add(_tick_frame(1, writer.n))
    log.add(_tick_frame(5, writer.n))  # refused (not the next tick), not written
    log.add(b"garbage")  # refused
    assert log.rejects.total == 2 and log.next_tick == 2
    end = {"run_id": "r", "tick": 2, "t": 0.02, "level": "info", "kind": "arrived", "source": "world",
           "message": "goal"}
    log.add(frames.encode([(topics.EVENTS, codec.encode(end))]))
    assert log.done and not log.faulted
    writer.close()
    rec = read_recording(tmp_path / "log.mcap")
    assert [p["tick"] for p in rec.messages[topics.pose(2)]] == [0, 1]
    assert [(e["tick"], e["kind"]) for e in rec.messages[topics.EVENTS]] == [(2, "arrived")]


def _cmd(tick: int, robot: int = 2) -> frames.Record:
    return (topics.cmd(robot), codec.encode({"run_id": "r", "tick": tick, "v": 0.5, "omega": 0.1}))


def _estimate(tick: int, robot: int = 2) -> frames.Record:
    return (topics.estimate(robot), codec.encode({"run_id": "r", "tick": tick, "rho": 2.0, "phi": -1.5,
                                                  "alpha": 0.0, "covariance": [0.0] * 9, "observability": 0.1}))


ALLOWED = {topics.cmd(2), topics.estimate(2)}


def test_the_world_accepts_a_well_formed_output_frame_as_sent():
    from flowform_services.world import check_output_frame

    records = [_cmd(4), _estimate(4)]
    got, command = check_output_frame(frames.encode(records), 2, 4, ALLOWED)
    assert [(topic, data) for topic, data, _ in got] == records and command["v"] == 0.5


@pytest.mark.parametrize(("records", "names"), [
    ([_cmd(4), _cmd(4)], "/robot/2/cmd twice in one frame"),
    ([_estimate(4)], "no /robot/2/cmd in the frame"),
    ([_cmd(3), _estimate(3)], "/robot/2/cmd: tick 3, expected 4"),
    ([_cmd(4, robot=3)], "/robot/3/cmd is not an output of robot 2"),
])
def test_the_world_refuses_an_output_frame_that_breaks_the_tick_rules(records, names):
    from flowform_services.world import check_output_frame

    with pytest.raises(MessageError, match=names):
        check_output_frame(frames.encode(records), 2, 4, ALLOWED)
