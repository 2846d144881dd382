"""The in-process runner: every node of the co-simulation stepped in one process.

Same nodes, same time model and same canonical message order as the services over the bus
(flowform_protocol.nodes), so both write the same recording.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flowform.agents import NavigationPlan
from flowform.navigation import Status
from flowform.scenario import Scenario
from flowform.world import Outcome
from flowform_protocol import packed, topics
from flowform_protocol.messages import Message
from flowform_protocol.nodes import (
    FollowerGroupNode,
    LeaderNode,
    WorldNode,
    command_arrays,
    command_table,
    estimate_table,
    input_frame,
)
from flowform_protocol.recording import LiveSink, RecordingWriter


@dataclass
class RunResult:
    outcome: Outcome
    ticks: int
    wall_time: float
    path: Path


def default_run_id(scenario: Scenario) -> str:
    return f"{scenario.name}-{scenario.seed}"


def robot_nodes(scenario: Scenario, run_id: str, plan: NavigationPlan | None = None
                ) -> list[LeaderNode | FollowerGroupNode]:
    """The leader's node and one node hosting every follower (their filters in one batch);
    ``plan``: the leader's, if made."""
    nodes: list[LeaderNode | FollowerGroupNode] = [LeaderNode(scenario, run_id, plan)]
    if scenario.n_robots > 1:
        nodes.append(FollowerGroupNode(scenario, run_id, list(range(2, scenario.n_robots + 1))))
    return nodes


def robots_of(node: LeaderNode | FollowerGroupNode) -> list[int]:
    """The robots a node hosts."""
    return node.robots if isinstance(node, FollowerGroupNode) else [node.robot]




def step_tick(world: WorldNode, robots: list[LeaderNode | FollowerGroupNode], previous: dict[str, Any],
              encoded: dict[str, bytes] | None = None) -> tuple[list[Message], dict[str, Any]]:
    """One tick of the time model (flowform.world) with every node in this process.

    Each robot gets the input frame the world would send it over the bus
    (nodes.input_frame); ``previous`` is what the last tick returned: its messages by topic
    (on the tables path, its commands table at topics.COMMANDS).  Returns the messages of this tick,
    and the next tick's ``previous``.

    ``encoded``: given (a dict) and the robots being the leader and one follower group (as
    robot_nodes makes them), the poses, bearings, commands and estimates go from node to
    node as arrays (columns.Table, :func:`_step_tables`) and into ``encoded`` as their
    recording's packed messages (channel topic -> bytes), not among the messages: the same
    bytes as the records would give, without building a record per robot."""
    groups = [node for node in robots if isinstance(node, FollowerGroupNode)]
    if encoded is not None and len(robots) == 2 and len(groups) == 1 and isinstance(robots[0], LeaderNode):
        return _step_tables(world, robots[0], groups[0], previous, encoded)
    previous = _records_of(previous)
    sent = world.start_tick()
    current = dict(sent)
    hosted = []
    active = set(world.active)
    for node in robots:
        if isinstance(node, FollowerGroupNode):
            frames = [input_frame(i, current, previous, world.moving, world.leader_of(i)) if i in active else None
                      for i in node.robots]
            out = [m for part in node.on_frames(frames) if part is not None for m in part]
        else:
            out = node.on_inputs(input_frame(node.robot, current, previous, world.moving,
                                             world.leader_of(node.robot)))
        sent += out
        current.update(out)
        hosted += [i for i in robots_of(node) if i in active]
    sent += world.finish_tick({i: current[topics.cmd(i)] for i in hosted})
    return sent, current


def _records_of(messages: dict[str, Any]) -> dict[str, Any]:
    """Messages by topic with a tick's commands table (the tables path's) as its records: the
    records path after a tick of the tables path (a caller may change paths between ticks),
    and the tables path's fallback to frames."""
    table = messages.get(topics.COMMANDS)
    return messages if table is None else {**messages, **dict(table.records())}


def _step_tables(world: WorldNode, leader: LeaderNode, group: FollowerGroupNode, previous: dict[str, Any],
                 encoded: dict[str, bytes]) -> tuple[list[Message], dict[str, Any]]:
    """step_tick with the per-robot kinds as tables: the leader reads its pose from the poses
    table; the group steps from the bearings table and the last tick's commands table
    (FollowerGroupNode.step_tables), or, on a tick that changes a member's state otherwise
    (a start, a re-link, a join, a formation change), from the frames of those tables'
    records, as step_tick does; the world integrates the commands table.  ``previous``
    holds the last tick's commands table at topics.COMMANDS."""
    k, run_id = world.tick, world.run_id
    sent, poses, bearings = world.start_tick_tables()
    current = dict(sent)
    current[topics.pose(1)] = poses.row(0)
    lead_out = leader.on_inputs(input_frame(1, current, previous, world.moving))
    lead = lead_out[0][1]  # its command first (LeaderNode.on_inputs), then its plan at tick 0
    sent += lead_out[1:]
    out = group.step_input_tables(k, bearings, previous.get(topics.COMMANDS), current)
    followers = [group.robots[j] for j in out.rows]
    commands = command_table(run_id, k, lead, followers, out)
    for topic, table in ((topics.POSES, poses), (topics.BEARINGS, bearings), (topics.COMMANDS, commands)):
        if table.robots:
            encoded[topic] = packed.encode(table)
    if followers:
        encoded[topics.ESTIMATES] = packed.encode(estimate_table(out, followers, run_id, k))
    robots, values, overridden = command_arrays(commands)
    vw = np.zeros((world.n, 2))
    vw[np.array(robots) - 1] = values
    sent += world.finish_tick_arrays(vw, overridden, Status(lead.get("status", "running")))
    return sent, {topics.COMMANDS: commands}


def run_in_process(scenario: Scenario, out: str | Path, run_id: str | None = None,
                   progress: Callable[[int, float], None] | None = None,
                   plan: NavigationPlan | None = None, joins: dict[int, int] | None = None,
                   live: LiveSink | None = None) -> RunResult:
    """Run the scenario to its end and record it to ``out``.  ``plan``: the leader's plan if
    already made (the pre-flight check's), so the streamline is traced once.  ``joins``: the
    tick at which each formation.late_join slot's follower turns up (as a process started
    late would); by default every slot is hosted from tick 0.  ``live``: where the recording
    also goes as written (the live Foxglove server)."""
    run_id = run_id or default_run_id(scenario)
    start = time.perf_counter()
    world = WorldNode(scenario, run_id)
    arrivals = {robot: 0 for robot in world.waiting} if joins is None else dict(joins)
    robots = robot_nodes(scenario, run_id, plan)
    writer = RecordingWriter(out, scenario.to_dict(), run_id, live=live)
    previous: dict[str, Any] = {}
    try:
        while not world.done:
            tick = world.tick
            for robot in sorted(r for r, at in arrivals.items() if at == tick):
                world.join(robot)
            encoded: dict[str, bytes] = {}
            sent, previous = step_tick(world, robots, previous, encoded)
            writer.write_tick(tick, sent, encoded)
            if progress is not None:
                progress(tick, time.perf_counter() - start)
    finally:
        writer.close()
    return RunResult(world.outcome, world.outcome.tick + 1, time.perf_counter() - start, Path(out))
