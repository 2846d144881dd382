"""The co-simulation's participants as pure message-in / message-out steps.

Each node wraps one participant of the pure core (flowform.world, flowform.agents) and turns
the messages it receives in a tick into the messages it sends, as ``(topic, payload)`` pairs
built with the typed messages of messages.py.  The in-process runner calls them directly;
each service wraps exactly one of them around a bus session.  Because the nodes hold all the
algorithmic state and nothing else, both produce the same messages.

Time model: see :mod:`flowform.world`.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np

from flowform.agents import FollowerAgent, FollowerOutput, LeaderAgent, NavigationPlan
from flowform.follower_batch import FollowerBatch, FollowerInputs
from flowform.navigation import Status
from flowform.scenario import Scenario
from flowform.world import Outcome, World
from flowform_protocol import topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import (
    Bearing,
    Clock,
    Command,
    Estimate,
    Event,
    Formation,
    Message,
    ObstaclePose,
    Plan,
    Pose,
    Proximity,
)

T = TypeVar("T")


class WorldNode:
    """Clock master: publishes poses and measurements, integrates commands, ends the run."""

    def __init__(self, scenario: Scenario, run_id: str) -> None:
        self.world = World(scenario)
        self.run_id = run_id
        self.tc = scenario.tc
        self.n = scenario.n_robots
        self.tick = 0
        self.outcome = Outcome(Status.RUNNING, 0, "")
        self.moving = tuple(sorted(self.world.motions))  # obstacles whose poses it publishes
        self.overridden: set[int] = set()  # robots whose safety layer acted in the last tick
        form = scenario.formation
        self.schedule = list(form["schedule"])  # entries still to apply, in time order
        self.transition = form["transition_time"]
        self.pending: list[dict[str, Any]] = []  # live formation commands for the next tick
        self.loss_events: list[Message] = []  # re-link events of the tick in progress

    def lose(self, robot: int, cause: str) -> None:
        """Follower ``robot`` was lost during this tick (``cause``: how the world knows); from
        the next tick on it is left out and whoever followed it follows its leader
        (formation.on_loss: relink).  The event goes into this tick's log."""
        relinked = self.world.lose(robot)
        lead = self.world.leader_of.get(robot, robot - 1)
        text = ", ".join(f"robot {i} now follows robot {lead}" for i in relinked) or "no robot followed it"
        self.loss_events.append(self.event("warning", "relink", f"robot {robot} lost ({cause}) at tick {self.tick}: "
                                           f"{text}"))

    @property
    def active(self) -> list[int]:
        """The robots still in the run (1..n less the lost), in order."""
        return [i for i in range(1, self.n + 1) if i not in self.world.lost]

    def leader_of(self, robot: int) -> int | None:
        """The robot ``robot`` follows now (None for the leader)."""
        return self.world.leader_of.get(robot)

    def command_formation(self, changes: list[dict[str, Any]]) -> None:
        """A live formation command (already checked, ``formation_problem``): applied at the
        next tick boundary, exactly as a schedule entry at that tick's time."""
        self.pending += changes

    def _formation_changes(self, k: int) -> list[dict[str, Any]]:
        """The changes that apply from tick k: schedule entries due by t = k tc, then live ones."""
        changes = []
        while self.schedule and self.schedule[0]["t"] <= k * self.tc + 1e-9:
            changes += self.schedule.pop(0)["followers"]
        changes, self.pending = changes + self.pending, []
        return changes

    def start_tick(self) -> list[Message]:
        """Step 1 of tick k: clock, true poses, noisy bearings (plus a start event at k=0)."""
        k, t, rid = self.tick, self.tick * self.tc, self.run_id
        out: list[Message] = [Clock(rid, k, t).record()]
        changes = self._formation_changes(k)
        if changes:
            out.append(Formation(rid, k, t, changes, self.transition).record())
            text = ", ".join(f"R{c['robot']} to rho_d {c['distance']:g} m, phi_d {c['bearing']:.4f} rad"
                             for c in changes)
            out.append(self.event("info", "formation", f"formation change: {text} over {self.transition:g} s"))
        for i, (x, y, th) in enumerate(self.world.poses, start=1):
            out.append(Pose(i, rid, k, t, float(x), float(y), float(th)).record())
        for j, (x, y, u, v) in self.world.obstacle_states().items():
            out.append(ObstaclePose(j, rid, k, t, x, y, 0.0, u, v).record())
        for i, (points, velocities) in self.world.proximity().items():
            out.append(Proximity(i, rid, k, points.tolist(), velocities.tolist()).record())
        for i, phi, alpha in self.world.measure():
            lead = self.world.leader_of[i]
            out.append(Bearing(i, rid, k, float(phi), float(alpha), None if lead == i - 1 else lead).record())
        if k == 0:
            out.append(self.event("info", "start", f"{self.n} robots, tc={self.tc:g} s"))
        return out

    def finish_tick(self, commands: dict[int, dict[str, Any]]) -> list[Message]:
        """Step 3 of tick k, given every robot's command payload: end or integrate (with an
        event when a robot's safety layer starts to override its command)."""
        out, self.loss_events = self.loss_events, []
        stopped = {"v": 0.0, "omega": 0.0}  # a lost robot stands where it is
        commands = {i: commands.get(i, stopped) if i not in self.world.lost else stopped for i in range(1, self.n + 1)}
        for i in range(1, self.n + 1):
            if commands[i].get("safety") and i not in self.overridden:
                clear = float(self.world.clearances()[i - 1])
                out.append(self.event("warning", "safety", f"robot {i}: the safety layer overrides its command "
                                      f"({clear:.2f} m from the nearest obstacle)"))
        self.overridden = {i for i in range(1, self.n + 1) if commands[i].get("safety")}
        lead = commands[1]
        self.outcome = self.world.check(self.tick, Status(lead.get("status", "running")))
        if self.outcome.status != Status.RUNNING:
            level = "info" if self.outcome.status == Status.ARRIVED else "error"
            return out + [self.event(level, self.outcome.status.value, self.outcome.message)]
        self.world.advance([(commands[i]["v"], commands[i]["omega"]) for i in range(1, self.n + 1)])
        self.tick += 1
        return out

    @property
    def done(self) -> bool:
        return self.outcome.status != Status.RUNNING

    def event(self, level: str, kind: str, message: str, source: str = "world", tick: int | None = None) -> Message:
        """An /events message of ``tick`` (default: the current tick)."""
        k = self.tick if tick is None else tick
        return Event(self.run_id, k, k * self.tc, level, kind, source, message).record()


def input_frame(robot: int, current: dict[str, T], previous: dict[str, T], moving: tuple[int, ...] = (),
                leader: int | None = None) -> dict[str, T]:
    """What ``robot`` receives in its input frame of tick k (topics.inputs_of; ``moving``: the
    indices of the moving obstacles): records of ``current`` (tick k) and of ``previous``
    (tick k-1; empty at k = 0), by topic; a record the tick does not have is left out.
    ``leader``: the robot a follower follows after a re-link, whose command it gets instead of
    robot i-1's."""
    routes = topics.inputs_of(robot, moving)
    if leader is not None and leader != robot - 1:
        routes = tuple((topics.cmd(leader) if topic == topics.cmd(robot - 1) else topic, offset)
                       for topic, offset in routes)
    return {topic: (current if offset == 0 else previous)[topic]
            for topic, offset in routes if topic in (current if offset == 0 else previous)}


def _proximity(message: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """A /robot/<i>/proximity message as (K, 2) points and velocities (agents.Proximity)."""
    if message is None:
        return None
    return (np.array(message["points"], dtype=float).reshape(-1, 2),
            np.array(message["velocities"], dtype=float).reshape(-1, 2))


class LeaderNode:
    """Robot 1: receives its true pose, sends its command (and its plan at tick 0)."""

    robot = 1

    def __init__(self, scenario: Scenario, run_id: str, plan: NavigationPlan | None = None) -> None:
        self.agent = LeaderAgent(scenario, plan)
        self.run_id = run_id
        self._pose = topics.pose(1)
        self._near = topics.topic("proximity", 1)
        self._obstacles = [(k, topics.topic("obstacle_pose", k)) for k in topics.moving_obstacles(scenario.data)]

    def on_inputs(self, messages: dict[str, dict[str, Any]]) -> list[Message]:
        """The output frame for one input frame (its messages by topic)."""
        pose = messages.get(self._pose)
        if pose is None:
            raise MessageError(f"no {self._pose}")
        k = pose["tick"]
        obstacles = {}
        for j, name in self._obstacles:
            ob = messages.get(name)
            if ob is None:
                raise MessageError(f"no {name}")
            obstacles[j] = (ob["x"], ob["y"], ob["u"], ob["v"])
        cmd = self.agent.step((pose["x"], pose["y"], pose["theta"]), obstacles, _proximity(messages.get(self._near)))
        out = [Command(1, self.run_id, k, cmd.v, cmd.omega, cmd.status.value, cmd.flow_speed,
                       True if cmd.safety else None).record()]
        if k == 0:
            plan = self.agent.plan
            out.append(Plan(self.run_id, 0, plan.field.condition_number, [float(g) for g in plan.field.strengths],
                            [[float(x), float(y)] for x, y in plan.streamline]).record())
        return out


class FollowerNode:
    """Robot i >= 2: receives its bearing of tick k and its leader's command of tick k-1."""

    def __init__(self, scenario: Scenario, run_id: str, index: int) -> None:
        if not 2 <= index <= scenario.n_robots:
            raise ValueError(f"follower index {index} outside 2..{scenario.n_robots}")
        self.agent = FollowerAgent(scenario, index)
        self.batch = FollowerBatch([self.agent], scenario.estimator["implementation"])  # a batch of one
        self.robot = index
        self.run_id = run_id
        self.leader = index - 1
        self._bearing, self._lead = topics.bearing(index), topics.cmd(index - 1)
        self._near = topics.topic("proximity", index)

    def on_inputs(self, messages: dict[str, dict[str, Any]]) -> list[Message]:
        """The output frame for one input frame: bearing(k) and robot i-1's cmd(k-1), none at
        k = 0 (the robots were at rest before it)."""
        k, inputs = self.parse(messages)
        return self.outputs(k, self.batch.step([inputs], k)[0])

    def parse(self, messages: dict[str, dict[str, Any]]) -> tuple[int, FollowerInputs]:
        """(tick k, the agent's inputs) of an input frame; MessageError if it is incomplete."""
        bearing = messages.get(self._bearing)
        if bearing is None:
            raise MessageError(f"no {self._bearing}")
        k = bearing["tick"]
        leader = bearing.get("leader", self.robot - 1)
        relinked = leader != self.leader
        lead_topic = topics.cmd(leader) if relinked else self._lead
        lead = messages.get(lead_topic)
        if (lead is None) != (k == 0) or (lead is not None and lead["tick"] != k - 1):
            raise MessageError(f"tick {k} needs {lead_topic} of tick {k - 1}")  # checked before any state changes
        if relinked:  # re-linked: the bearing is of another robot now, and so is the command
            self.leader, self._lead = leader, lead_topic
        u_lead = (0.0, 0.0) if lead is None else (lead["v"], lead["omega"])
        for change in messages.get(topics.FORMATION, {}).get("followers", ()):
            if change["robot"] == self.robot:
                self.agent.set_setpoint(k, change["distance"], change["bearing"])
        if relinked:
            self.agent.relink(k)  # the batch restarts the filter from this tick's measurement
        return k, ((bearing["phi"], bearing["alpha"]), u_lead, _proximity(messages.get(self._near)))

    def outputs(self, k: int, out: FollowerOutput) -> list[Message]:
        """The output frame of tick k for the agent's output."""
        rho, phi, alpha = out.estimate.tolist()  # plain floats, as the encoder wants
        i, rid = self.robot, self.run_id
        return [Command(i, rid, k, out.v, out.omega, safety=True if out.safety else None).record(),
                Estimate(i, rid, k, rho, phi, alpha, out.covariance.ravel().tolist(), out.observability,
                         out.excitation).record()]


class FollowerGroupNode:
    """Followers ``indices`` hosted together: their filters run as one batch (FollowerBatch,
    the scenario's estimator.implementation), their messages are those of a FollowerNode each.

    ``on_inputs`` takes the union of the followers' input frames (their topics never overlap)
    and returns the union of their output frames, in robot order; ``on_frames`` the same with
    one input frame and one output frame per follower."""

    def __init__(self, scenario: Scenario, run_id: str, indices: list[int]) -> None:
        self.nodes = [FollowerNode(scenario, run_id, i) for i in indices]
        self.robots = list(indices)
        self.robot = self.robots[0]
        self.batch = FollowerBatch([node.agent for node in self.nodes], scenario.estimator["implementation"])

    def on_frames(self, frames: list[dict[str, dict[str, Any]] | None]) -> list[list[Message] | None]:
        """One output frame per follower for one input frame per follower (in ``robots`` order);
        a follower without a frame (lost, in replay) is not stepped and gets None."""
        parsed = [None if frame is None else node.parse(frame) for node, frame in zip(self.nodes, frames, strict=True)]
        ticks = {p[0] for p in parsed if p is not None}
        if len(ticks) != 1:
            raise MessageError(f"a group's input frames are of different ticks {sorted(ticks)}")
        k = ticks.pop()
        results = self.batch.step([None if p is None else p[1] for p in parsed], k)
        return [None if out is None else node.outputs(k, out) for node, out in zip(self.nodes, results, strict=True)]

    def on_inputs(self, messages: dict[str, dict[str, Any]]) -> list[Message]:
        """The group's output frame (every follower's records, robot order) for its input frame."""
        return [m for out in self.on_frames([messages] * len(self.nodes)) for m in out]
