"""The in-process runner's tables path (runner.step_tick with ``packed``): poses, bearings,
commands and estimates passed from node to node as arrays (columns.Table) write the same
recording, byte for byte, as the records path (every message a record, as over the bus),
on the ticks it steps from the tables and on those where a member's state changes otherwise
(a start, a formation change, a join, a loss and its re-link) and it steps from frames."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, paper_scenario

from flowform.scenario import load_scenario, scenario_from_dict
from flowform_cli.runner import robot_nodes, step_tick
from flowform_protocol import columns
from flowform_protocol.messages import Command
from flowform_protocol.nodes import FollowerGroupNode, WorldNode
from flowform_protocol.recording import RecordingWriter, read_recording


def record(scenario, path, tables: bool, joins=None, losses=None) -> dict[str, int]:
    """Run ``scenario`` to its end through step_tick (tables or records), recording to
    ``path``; ``joins``/``losses``: robot -> tick it turns up / is lost.  Returns how many
    ticks the follower group stepped from frames and in all."""
    world, robots = WorldNode(scenario, "t"), robot_nodes(scenario, "t")
    group = robots[1]
    counts = {"frames": 0, "ticks": 0}
    step_frames = group.step_frames

    def counted(frames):
        counts["frames"] += 1
        return step_frames(frames)

    group.step_frames = counted  # the real step, counted
    writer = RecordingWriter(path, scenario.to_dict(), "t")
    previous: dict = {}
    joins = {r: 0 for r in world.waiting} if joins is None else joins
    while not world.done:
        tick = world.tick
        for robot, at in sorted((joins or {}).items()):
            if at == tick:
                world.join(robot)
        for robot, at in sorted((losses or {}).items()):
            if at == tick:
                world.lose(robot, "test")
        packed = {} if tables else None
        sent, previous = step_tick(world, robots, previous, packed)
        writer.write_tick(tick, sent, packed)
        counts["ticks"] += 1
    writer.close()
    return counts


def changing_scenario():
    """Six robots, one of them joining late, re-linking on a loss, two formation changes."""
    data = paper_scenario().with_overrides(followers=5, late_join=1, duration=1.5).to_dict()
    data["formation"].update(on_loss="relink", transition_time=0.2,
                             schedule=[{"t": 0.3, "followers": [{"robot": 2, "distance": 1.5, "bearing": 4.0}]},
                                       {"t": 0.8, "followers": [{"robot": 5, "distance": 1.2, "bearing": 4.5}]}])
    return scenario_from_dict(data, "changing")


def walled_scenario():
    """The paper scenario with a wall across follower 2's heading 1 m ahead (its safety
    layer overrides its command, test_motion's reading)."""
    data = paper_scenario().with_overrides(duration=1.5).to_dict()
    lead = np.array(data["leader"]["start"])
    follower = lead[:2] + np.array(data["formation"]["followers"][0]["start_offset"])
    heading = data["formation"]["followers"][0]["heading"]
    ahead = follower + 1.0 * np.array([np.cos(heading), np.sin(heading)])
    normal = np.array([-np.sin(heading), np.cos(heading)])
    wall = [list(ahead - 3.0 * normal), list(ahead - 1.4 * normal), list(ahead + 0.2 * normal)]
    data["obstacles"].append({"name": "wall", "points": wall, "closed": False})
    data["robot"]["safety_margin"] = 0.1
    return scenario_from_dict(data, "walled")


@pytest.mark.parametrize("case", ["changes", "crossing", "walled", "filterpy"])
def test_the_tables_path_records_the_bytes_of_the_records_path(case, tmp_path):
    joins = losses = None
    if case == "changes":
        scenario, joins, losses = changing_scenario(), {6: 40}, {3: 90}
    elif case == "walled":
        scenario = walled_scenario()
    elif case == "crossing":  # a moving obstacle, range readings
        scenario = load_scenario(ROOT / "scenarios" / "crossing.yaml").with_overrides(followers=4, duration=1.0)
    else:
        data = paper_scenario().with_overrides(followers=3, duration=1.0).to_dict()
        data["estimator"]["implementation"] = "filterpy"
        scenario = scenario_from_dict(data, "filterpy")
    tables = record(scenario, tmp_path / "tables.mcap", True, joins, losses)
    plain = record(scenario, tmp_path / "records.mcap", False, joins, losses)
    assert (tmp_path / "tables.mcap").read_bytes() == (tmp_path / "records.mcap").read_bytes()
    assert plain["frames"] == plain["ticks"]  # the records path steps every tick from frames
    # the tables path: from frames only on the ticks that change a member's state otherwise
    assert 1 <= tables["frames"] < tables["ticks"] / 4, tables
    if case == "changes":  # tick 0, the join ticks, the two changes, the loss
        assert tables["frames"] >= 4
    if case == "walled":  # the safety layer's flag and event went through the tables
        rec = read_recording(tmp_path / "tables.mcap")
        assert "safety" in [e["kind"] for e in rec.messages["/events"]]
        assert any(m.get("safety") for m in rec.messages["/robot/2/cmd"])


def test_a_group_steps_from_frames_on_a_tick_that_changes_a_member():
    """step_tables declines (None) where parsing the frames would change a member's state."""
    scenario = changing_scenario()
    world, (_, group) = WorldNode(scenario, "t"), robot_nodes(scenario, "t")
    assert isinstance(group, FollowerGroupNode)
    _, _, bearings = world.start_tick_tables()
    lead = np.zeros((world.n + 1, 2))
    assert group.step_tables(0, bearings, lead, {}) is None  # tick 0: every filter starts
    for node in group.nodes:  # as after their first frames
        node.started = True
    group._steady = None
    present = np.isin(group.robots, bearings.robots)
    assert not present.all()  # robot 6 waits to join: the others step from the tables
    out = group.step_tables(1, bearings, lead, {})
    assert out is not None and [group.robots[j] for j in out.rows] == bearings.robots
    assert group.step_tables(1, bearings, lead, {"/formation": {}}) is None
    lead[2] = np.nan  # robot 3's leader has no command of the last tick
    assert group.step_tables(1, bearings, lead, {}) is None
    relinked = columns.Table("bearing", bearings.robots, bearings.common,
                             [*bearings.fields[:2], ("leader", {2: 2})])  # robot 4 now follows robot 2
    assert group.step_tables(1, relinked, np.zeros((world.n + 1, 2)), {}) is None


def test_a_commands_table_has_the_records_of_the_leader_and_the_followers():
    """columns.Table of commands (a leader's status and flow speed, followers' safety flags)
    gives the records messages.py builds, and encodes to the bytes of their columns message."""
    rng = np.random.default_rng(3)
    v, w = rng.normal(size=5), rng.normal(size=5)
    vs, ws = v.tolist(), w.tolist()  # (messages hold plain floats)
    table = columns.Table("cmd", [1, 2, 3, 5, 7], {"run_id": "r", "tick": 9},
                          [("v", v), ("omega", w), ("status", {0: "running"}),
                           ("flow_speed", np.array([0.7, np.nan, np.nan, np.nan, np.nan])),
                           ("safety", {2: True, 4: True})], ("flow_speed",))
    expected = [Command(1, "r", 9, vs[0], ws[0], "running", 0.7).record()] + [
        Command(i, "r", 9, vs[r], ws[r], None, None, True if r in (2, 4) else None).record()
        for r, i in enumerate([2, 3, 5, 7], start=1)]
    assert table.records() == expected
    assert [table.row(r) for r in range(5)] == [p for _, p in expected]
    assert table.encode_legacy() == columns.encode([(int(t.split("/")[2]), p) for t, p in expected])
    with pytest.raises(ValueError, match="optional fields"):
        columns.Table("cmd", [1], {}, [("status", {0: "running"}), ("v", v[:1])])
