"""The in-process runner: every node of the co-simulation stepped in one process.

Same nodes, same time model and same canonical message order as the services over the bus
(flowform.nodes), so both write the same recording.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from flowform.nodes import FollowerNode, LeaderNode, Message, WorldNode
from flowform.scenario import Scenario
from flowform.world import Outcome
from flowform_protocol import topics
from flowform_protocol.recording import RecordingWriter


@dataclass
class RunResult:
    outcome: Outcome
    ticks: int
    wall_time: float
    path: Path


def default_run_id(scenario: Scenario) -> str:
    return f"{scenario.name}-{scenario.seed}"


def step_tick(world: WorldNode, leader: LeaderNode, followers: list[FollowerNode],
              previous: dict[int, dict]) -> tuple[list[Message], dict[int, dict]]:
    """One tick of the time model (flowform.world) with every node in this process.

    ``previous`` holds each robot's command payload of the last tick (what followers receive
    from their leader).  Returns every message of the tick and this tick's commands."""
    sent = world.start_tick()
    inbox = dict(sent)
    sent += leader.on_tick(inbox[topics.pose(1)])
    for node in followers:
        sent += node.on_tick(inbox[topics.bearing(node.index)], previous.get(node.index - 1))
    commands = {topics.robot_of(topic): payload for topic, payload in sent if topics.kind_of(topic) == "cmd"}
    sent += world.finish_tick(commands)
    return sent, commands


def run_in_process(scenario: Scenario, out: str | Path, run_id: str | None = None,
                   progress: Callable[[int, float], None] | None = None) -> RunResult:
    """Run the scenario to its end and record it to ``out``."""
    run_id = run_id or default_run_id(scenario)
    start = time.perf_counter()
    world = WorldNode(scenario, run_id)
    leader = LeaderNode(scenario, run_id)
    followers = [FollowerNode(scenario, run_id, i) for i in range(2, scenario.n_robots + 1)]
    writer = RecordingWriter(out, scenario.to_dict(), run_id)
    previous: dict[int, dict] = {}
    try:
        while not world.done:
            tick = world.tick
            sent, previous = step_tick(world, leader, followers, previous)
            writer.write_tick(tick, sent)
            if progress is not None:
                progress(tick, time.perf_counter() - start)
    finally:
        writer.close()
    return RunResult(world.outcome, world.outcome.tick + 1, time.perf_counter() - start, Path(out))
