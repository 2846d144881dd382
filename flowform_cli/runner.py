"""The in-process runner: every node of the co-simulation stepped in one process.

Same nodes, same time model and same canonical message order as the services over the bus
(flowform_protocol.nodes), so both write the same recording.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from flowform.agents import NavigationPlan
from flowform.scenario import Scenario
from flowform.world import Outcome
from flowform_protocol import topics
from flowform_protocol.messages import Message
from flowform_protocol.nodes import FollowerGroupNode, LeaderNode, WorldNode, input_frame
from flowform_protocol.recording import RecordingWriter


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


#: The recording channel of the followers' estimates (one columns message a tick).
ESTIMATES = topics.spec_columns_topic("estimate")


def step_tick(world: WorldNode, robots: list[LeaderNode | FollowerGroupNode], previous: dict[str, dict],
              packed: dict[str, bytes] | None = None) -> tuple[list[Message], dict[str, dict]]:
    """One tick of the time model (flowform.world) with every node in this process.

    Each robot gets the input frame the world would send it over the bus
    (nodes.input_frame); ``previous`` holds every message of the last tick by topic.
    Returns the messages of this tick, and the same by topic (the next tick's ``previous``).

    ``packed``: given (a dict), the followers' estimates of the one follower group are not
    among the messages but put in it as their recording's columns message (the estimates
    channel's topic -> bytes, nodes.estimate_columns), never having been records: nothing in
    the tick reads them, and the recording gets the same bytes."""
    sent = world.start_tick()
    current = dict(sent)
    hosted = []
    active = set(world.active)
    # (with several groups their estimates would be one columns message: they go as records)
    arrays = packed is not None and sum(isinstance(node, FollowerGroupNode) for node in robots) == 1
    for node in robots:
        if isinstance(node, FollowerGroupNode):
            frames = [input_frame(i, current, previous, world.moving, world.leader_of(i)) if i in active else None
                      for i in node.robots]
            out = [m for part in node.on_frames(frames, estimates=not arrays) if part is not None for m in part]
            if arrays and node.estimates is not None:
                packed[ESTIMATES] = node.estimates
        else:
            out = node.on_inputs(input_frame(node.robot, current, previous, world.moving,
                                             world.leader_of(node.robot)))
        sent += out
        current.update(out)
        hosted += [i for i in robots_of(node) if i in active]
    sent += world.finish_tick({i: current[topics.cmd(i)] for i in hosted})
    return sent, current


def run_in_process(scenario: Scenario, out: str | Path, run_id: str | None = None,
                   progress: Callable[[int, float], None] | None = None,
                   plan: NavigationPlan | None = None, joins: dict[int, int] | None = None) -> RunResult:
    """Run the scenario to its end and record it to ``out``.  ``plan``: the leader's plan if
    already made (the pre-flight check's), so the streamline is traced once.  ``joins``: the
    tick at which each formation.late_join slot's follower turns up (as a process started
    late would); by default every slot is hosted from tick 0."""
    run_id = run_id or default_run_id(scenario)
    start = time.perf_counter()
    world = WorldNode(scenario, run_id)
    arrivals = {robot: 0 for robot in world.waiting} if joins is None else dict(joins)
    robots = robot_nodes(scenario, run_id, plan)
    writer = RecordingWriter(out, scenario.to_dict(), run_id)
    previous: dict[str, dict] = {}
    try:
        while not world.done:
            tick = world.tick
            for robot in sorted(r for r, at in arrivals.items() if at == tick):
                world.join(robot)
            packed: dict[str, bytes] = {}
            sent, previous = step_tick(world, robots, previous, packed)
            writer.write_tick(tick, sent, packed)
            if progress is not None:
                progress(tick, time.perf_counter() - start)
    finally:
        writer.close()
    return RunResult(world.outcome, world.outcome.tick + 1, time.perf_counter() - start, Path(out))
