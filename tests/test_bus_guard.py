"""Every frame a service receives is checked before it is used: what cannot be a participant's
frame is refused and the run goes on; two different well-formed frames for one sender and tick
are a named fault; non-finite numbers never enter a frame.  (The same over a real bus, under a
rogue session, is tests/test_cosim.py and the fuzz harness's bus path.)"""

from __future__ import annotations

import json
import math

import pytest
from conftest import paper_scenario

from flowform_protocol import codec, frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.nodes import WorldNode
from flowform_protocol.recording import RecordingWriter, read_recording
from flowform_services.agent_loop import input_frame_of, shutdown_problem
from flowform_services.bus import Inbound, ServiceError
from flowform_services.logger import LogStream
from flowform_services.world import check_output_frame

CMD = b'{"run_id":"r","tick":3,"v":0.5,"omega":0.1}'


@pytest.mark.parametrize("number", [b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e400", b"1e300", b"9" * 30])
def test_non_finite_or_huge_numbers_are_refused_on_reading(number):
    data = CMD.replace(b"0.5", number)
    named = r"^not valid JSON: -?(NaN|Infinity) is not a JSON number$|^cmd message: v: "  # the number, or field v
    with pytest.raises(MessageError, match=named):
        codec.check("cmd", codec.decode(data))


def test_non_finite_numbers_never_enter_a_frame():
    with pytest.raises(MessageError, match="v is not finite"):
        codec.encode({"run_id": "r", "tick": 3, "v": math.nan, "omega": 0.0})
    with pytest.raises(MessageError, match=r"covariance\.4 is not finite"):
        codec.encode({"covariance": [0.0, 1.0, 2.0, 3.0, math.inf]})
    assert codec.encode({"v": 1e15}) == b'{"v":1000000000000000.0}'
    with pytest.raises(MessageError, match=r"^x\.1 is not finite"):
        codec.encode({"name": "NaN", "x": [1.0, -math.inf]})
    # text that only says NaN or Infinity is not a number: the same bytes as the strict encoder's
    text = {"run_id": "NaN-Infinity", "message": "phi is NaN", "v": -0.0, "w": 5e-324}
    assert codec.encode(text) == json.dumps(text, separators=(",", ":"), allow_nan=False).encode()


def test_the_world_refuses_an_output_frame_of_another_run_robot_or_tick():
    allowed = set(topics.outputs_of(2))
    frame = frames.encode([("/robot/2/cmd", CMD.replace(b'"r"', b'"other"'))])
    with pytest.raises(MessageError, match="run id 'other'"):
        check_output_frame(frame, 2, 3, allowed, "r")
    own = frames.encode([("/robot/2/cmd", CMD)])
    with pytest.raises(MessageError, match="not an output of robot 3"):
        check_output_frame(own, 3, 3, set(topics.outputs_of(3)), "r")
    with pytest.raises(MessageError, match="tick 3, expected 4"):
        check_output_frame(own, 2, 4, allowed, "r")
    records, command = check_output_frame(own, 2, 3, allowed, "r")
    assert command["v"] == 0.5 and records[0][0] == "/robot/2/cmd"


def test_an_input_frame_is_refused_unless_whole_and_of_the_run():
    message = b'{"run_id":"r","tick":4,"phi":0.1,"alpha":0.0}'
    bearing = frames.encode([("/robot/2/bearing", message)])
    assert input_frame_of(Inbound("/world/to/2", bearing), "r")[0] == 4
    assert "another run" in input_frame_of(Inbound("/world/to/2", bearing), "s")
    assert "twice" in input_frame_of(Inbound("/world/to/2", bearing * 2), "r")  # (records concatenate)
    assert "cut off" in input_frame_of(Inbound("/world/to/2", bearing[:-1]), "r")
    nan = frames.encode([("/robot/2/bearing", message.replace(b"0.1", b"NaN"))])
    assert "NaN is not a JSON number" in input_frame_of(Inbound("/world/to/2", nan), "r")
    huge = frames.encode([("/robot/2/bearing", message.replace(b"0.1", b"1e999"))])
    assert "phi" in input_frame_of(Inbound("/world/to/2", huge), "r")


def test_a_shutdown_that_cannot_be_the_worlds_is_refused():
    assert shutdown_problem('{"ok":true,"reason":"arrived","tick":40}', 40) is None
    assert "before tick 41" in shutdown_problem('{"ok":true,"reason":"","tick":40}', 41)
    assert "not {" in shutdown_problem('{"ok":true}', 0)
    assert "not valid JSON" in shutdown_problem("garbage", 0)


def test_the_logger_refuses_foreign_frames_and_names_a_conflict(tmp_path):
    scenario = paper_scenario(duration=1.0)
    world = WorldNode(scenario, "r")
    tick0 = frames.encode((t, codec.encode(p)) for t, p in world.start_tick())
    writer = RecordingWriter(tmp_path / "log.mcap", scenario.to_dict(), "r")
    log = LogStream(writer, None, "r", scenario.tc)
    for bad in [b"garbage", tick0[:-1], tick0.replace(b'"run_id":"r"', b'"run_id":"x"'),
                tick0.replace(b'"tick":0', b'"tick":7'), tick0.replace(b'"x":', b'"x":NaN,"y0":', 1)]:
        log.add(bad)
    assert log.next_tick == 0 and log.rejects.total == 5
    log.add(tick0)
    log.add(tick0)  # an exact copy: refused, not written twice
    assert log.next_tick == 1 and log.rejects.total == 6
    other = frames.encode([(topics.EVENTS, codec.encode(world.event("info", "start", "forged", tick=0)[1]))])
    with pytest.raises(ServiceError, match="two different frames on /world/log for tick 0: one of them is forged"):
        log.add(other)
    log.write_fault("logger: two different frames")
    writer.close()
    rec = read_recording(tmp_path / "log.mcap")
    assert [(e["tick"], e["kind"]) for e in rec.messages[topics.EVENTS]] == [(0, "start"), (1, "fault")]
    assert json.loads(json.dumps(rec.messages[topics.EVENTS][-1]))["source"] == "logger"


def test_the_launcher_names_the_tick_of_a_fault():
    from flowform_cli.cosim import _with_tick

    lines = {"world": [], "logger": ["logger: the world disappeared after tick 56"]}
    assert _with_tick("world: killed (SIGKILL)", lines, 50) == "world: killed (SIGKILL) at tick 57"
    lines = {"world": [], "logger": ["logger: the world disappeared after tick -1"]}
    assert _with_tick("world: killed (SIGKILL)", lines, -1) == "world: killed (SIGKILL) at tick 0 (start-up)"
    lines = {"world": ["follower-3: killed (SIGKILL) at tick 12"], "logger": []}
    assert _with_tick("follower-3: killed (SIGKILL)", lines, 10) == "follower-3: killed (SIGKILL) at tick 12"
    assert _with_tick("leader: killed (SIGKILL)", {}, -1) == "leader: killed (SIGKILL) at tick 0 (start-up)"


def _log_frames(scenario, ticks: int) -> list[bytes]:
    """world/log frames of ticks 0..ticks-1 (the world's records, robots standing still)."""
    world, out = WorldNode(scenario, "r"), []
    for _ in range(ticks):
        records = world.start_tick()
        records += world.finish_tick({i: {"v": 0.0, "omega": 0.0} for i in range(1, scenario.n_robots + 1)})
        out.append(frames.encode((t, codec.encode(p)) for t, p in records))
    return out


@pytest.mark.parametrize("forged", [True, False])
def test_a_shutdown_before_the_end_is_taken_only_if_the_frames_stop_at_its_tick(tmp_path, forged):
    """The logger's inbox holds a shutdown naming tick 2 while it has written ticks 0-1 (it lags):
    it takes the frames up to tick 2; a frame of tick 3 after it shows the shutdown forged (the
    run goes on), silence shows it the world's."""
    import queue
    import types

    from flowform_services.agent_loop import Stop
    from flowform_services.logger import _before_the_end

    scenario = paper_scenario(duration=1.0)
    log_frames = _log_frames(scenario, 4)
    writer = RecordingWriter(tmp_path / "log.mcap", scenario.to_dict(), "r")
    log = LogStream(writer, None, "r", scenario.tc)
    for data in log_frames[:2]:
        log.add(data)
    bus = types.SimpleNamespace(inbox=queue.Queue())
    for data in log_frames[2:] if forged else log_frames[2:3]:
        bus.inbox.put(Inbound(topics.WORLD_LOG, data))
    stop = Stop(json.dumps({"ok": False, "reason": "x", "tick": 2}))
    verdict = _before_the_end(bus, log, stop, wait=5.0)
    writer.close()
    assert verdict == ("forged" if forged else "stop")
    assert log.next_tick == (4 if forged else 3)
    assert log.rejects.counts.get("/control/shutdown", 0) == (1 if forged else 0)
