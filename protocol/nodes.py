"""The co-simulation's participants as pure message-in / message-out steps.

Each node wraps one participant of the pure core (flowform.world, flowform.agents) and turns
the messages it receives in a tick into the messages it sends, as ``(topic, payload)`` pairs
built with the typed messages of messages.py.  The in-process runner calls them directly;
each service wraps exactly one of them around a bus session.  Because the nodes hold all the
algorithmic state and nothing else, both produce the same messages.

Time model: see :mod:`flowform.world`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np

from flowform.agents import FollowerAgent, LeaderAgent, NavigationPlan
from flowform.follower_batch import BatchOutput, FollowerBatch, FollowerInputs
from flowform.navigation import Status
from flowform.scenario import Scenario
from flowform.world import Outcome, World
from flowform_protocol import columns, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import (
    Clock,
    Command,
    Estimate,
    Event,
    Formation,
    Message,
    ObstaclePose,
    Plan,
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
        self.joining: list[int] = []  # late joiners hosted, not in the run yet (join)
        self.setpoints: dict[int, dict[str, Any]] = {}  # the last formation change of each robot

    def lose(self, robots: int | list[int], cause: str) -> None:
        """Followers ``robots`` (one, or a group's) were lost during this tick (``cause``: how
        the world knows); from the next tick on they are left out and whoever followed one of
        them follows the last robot before it still in the run (formation.on_loss: relink).
        The event goes into this tick's log."""
        robots = [robots] if isinstance(robots, int) else sorted(robots)
        relinked = self.world.lose(robots)
        text = (", ".join(f"robot {i} now follows robot {lead}" for i, lead in relinked.items())
                or "no robot followed it")
        who = f"robot {robots[0]}" if len(robots) == 1 else "robots " + ", ".join(map(str, robots))
        self.loss_events.append(self.event("warning", "relink", f"{who} lost ({cause}) at tick {self.tick}: {text}"))

    def join(self, robot: int) -> None:
        """Late joiner ``robot`` (a formation.late_join slot) is hosted now: it enters the run
        at the next tick boundary it can spawn at (World.spawn_pose, clear of obstacles and
        robots), in the order of the slots."""
        if robot not in self.joining:
            self.joining.append(robot)
            self.joining.sort()

    def unjoin(self, robots: list[int]) -> None:
        """Late joiners ``robots`` left before they joined: no longer hosted."""
        self.joining = [r for r in self.joining if r not in robots]

    def _joins(self) -> list[Message]:
        """The join events of this tick: each joiner in turn whose turn it is (every slot
        before it is in the run) and whose spawn is clear."""
        out = []
        world = self.world
        while self.joining and world.waiting and self.joining[0] == min(world.waiting):
            robot = self.joining[0]
            # hosted at tick 0: at its own start (checked when the scenario loaded)
            pose = world.poses[robot - 1].copy() if self.tick == 0 else world.spawn_pose(robot)
            if self.tick > 0 and world.spawn_blocked(robot, pose) is not None:
                break  # the tail moves on: try again at the next tick
            self.joining.pop(0)
            lead = world.join(robot, pose)
            out.append(self.event("info", "join", f"robot {robot} joined at tick {self.tick}: it follows robot {lead} "
                                  f"(the tail), from ({pose[0]:.2f}, {pose[1]:.2f})", follower=robot, leader=lead))
        return out

    @property
    def active(self) -> list[int]:
        """The robots in the run (1..n less the lost and those waiting to join), in order."""
        return [i for i in range(1, self.n + 1) if i not in self.world.lost and i not in self.world.waiting]

    @property
    def waiting(self) -> set[int]:
        """The late-join slots not in the run yet."""
        return self.world.waiting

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

    def formation_messages(self, k: int, joins: Sequence[Message] = ()) -> list[Message]:
        """The formation changes that apply from tick k (the schedule's, then live ones; a
        joiner of this tick, ``joins``, takes the setpoint the formation holds for it now,
        made while it waited) as the tick's /formation message and its event; none if nothing
        changes."""
        changes = self._formation_changes(k)
        named = {c["robot"] for c in changes}
        changes = [self.setpoints[e["follower"]] for _, e in joins
                   if e["follower"] in self.setpoints and e["follower"] not in named] + changes
        self.setpoints.update((c["robot"], c) for c in changes)
        if not changes:
            return []
        text = ", ".join(f"R{c['robot']} to rho_d {c['distance']:g} m, phi_d {c['bearing']:.4f} rad" for c in changes)
        return [Formation(self.run_id, k, k * self.tc, changes, self.transition).record(),
                self.event("info", "formation", f"formation change: {text} over {self.transition:g} s", tick=k)]

    def start_tick(self) -> list[Message]:
        """Step 1 of tick k: clock, true poses, noisy bearings (plus a start event at k=0)."""
        out, poses, bearings = self.start_tick_tables()
        return out + poses.records() + bearings.records()

    def start_tick_tables(self) -> tuple[list[Message], columns.Table, columns.Table]:
        """:meth:`start_tick` with the poses and the bearings as tables (columns.Table), not
        among the messages."""
        k, t, rid = self.tick, self.tick * self.tc, self.run_id
        out: list[Message] = [Clock(rid, k, t).record()]
        joins = self._joins() if self.joining else []
        out += self.formation_messages(k, joins)
        common = {"run_id": rid, "tick": k}
        xyt = self.world.poses
        poses = columns.Table("pose", list(range(1, self.n + 1)), common,
                              [("t", np.full(self.n, t)), ("x", xyt[:, 0]), ("y", xyt[:, 1]), ("theta", xyt[:, 2])])
        for j, (x, y, u, v) in self.world.obstacle_states().items():
            out.append(ObstaclePose(j, rid, k, t, x, y, 0.0, u, v).record())
        for i, (points, velocities) in self.world.proximity().items():
            out.append(Proximity(i, rid, k, points.tolist(), velocities.tolist()).record())
        measured, phi, alpha = self.world.measure_arrays()
        leader_of = self.world.leader_of
        robots = measured.tolist()
        relinked = {r: leader_of[i] for r, i in enumerate(robots) if leader_of[i] != i - 1}  # the robot it follows now
        bearings = columns.Table("bearing", robots, common, [("phi", phi), ("alpha", alpha), ("leader", relinked)])
        if k == 0:
            out.append(self.event("info", "start", f"{self.n} robots, tc={self.tc:g} s"))
        return out + joins, poses, bearings

    def finish_tick(self, commands: dict[int, dict[str, Any]]) -> list[Message]:
        """Step 3 of tick k, given every robot's command payload: end or integrate (with an
        event when a robot's safety layer starts to override its command)."""
        absent = self.world.lost | self.world.waiting
        given = [commands.get(i) if i not in absent else None for i in range(1, self.n + 1)]
        vw = np.array([(0.0, 0.0) if c is None else (c["v"], c["omega"]) for c in given], dtype=float)
        overridden = {i for i, c in enumerate(given, start=1) if c is not None and c.get("safety")}
        lead = given[0] or {}
        return self.finish_tick_arrays(vw, overridden, Status(lead.get("status", "running")))

    def finish_tick_arrays(self, commands: np.ndarray, overridden: set[int], leader_status: Status) -> list[Message]:
        """:meth:`finish_tick` given every robot's (v, omega) as (n, 2) (zero for a robot not in
        the run: it stands where it is), the robots whose safety layer acted and the leader's
        status."""
        out, self.loss_events = self.loss_events, []
        for i in sorted(overridden - self.overridden):
            clear = float(self.world.clearances()[i - 1])
            out.append(self.event("warning", "safety", f"robot {i}: the safety layer overrides its command "
                                  f"({clear:.2f} m from the nearest obstacle)"))
        self.overridden = set(overridden)
        self.outcome = self.world.check(self.tick, leader_status)
        if self.outcome.status != Status.RUNNING:
            level = "info" if self.outcome.status == Status.ARRIVED else "error"
            return out + [self.event(level, self.outcome.status.value, self.outcome.message)]
        self.world.advance(commands)
        self.tick += 1
        return out

    @property
    def done(self) -> bool:
        return self.outcome.status != Status.RUNNING

    def event(self, level: str, kind: str, message: str, source: str = "world", tick: int | None = None,
              follower: int | None = None, leader: int | None = None) -> Message:
        """An /events message of ``tick`` (default: the current tick); ``follower``, ``leader``
        on a join event."""
        k = self.tick if tick is None else tick
        return Event(self.run_id, k, k * self.tc, level, kind, source, message, follower, leader).record()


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


def proximity_reading(message: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """A /robot/<i>/proximity message as (K, 2) points and velocities (agents.Proximity), the
    reading a robot's safety layer takes; None for None."""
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
        # the plan message of tick 0, made now: its condition number is an SVD (milliseconds),
        # which would make the run's first tick late
        made = self.agent.plan
        self._plan = Plan(run_id, 0, made.field.condition_number, [float(g) for g in made.field.strengths],
                          [[float(x), float(y)] for x, y in made.streamline]).record()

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
        reading = proximity_reading(messages.get(self._near))
        cmd = self.agent.step((pose["x"], pose["y"], pose["theta"]), obstacles, reading)
        out = [Command(1, self.run_id, k, cmd.v, cmd.omega, cmd.status.value, cmd.flow_speed,
                       True if cmd.safety else None).record()]
        if k == 0:
            out.append(copy.deepcopy(self._plan))  # (a caller may keep or change what it gets)
        return out


class FollowerNode:
    """Robot i >= 2: receives its bearing of tick k and its leader's command of tick k-1."""

    def __init__(self, scenario: Scenario, run_id: str, index: int, stepped: bool = True) -> None:
        """``stepped``: the node steps its agent itself (a batch of one); False for a member of a
        FollowerGroupNode, whose batch steps it (the node then only parses its frames)."""
        if not 2 <= index <= scenario.n_robots:
            raise ValueError(f"follower index {index} outside 2..{scenario.n_robots}")
        self.agent = FollowerAgent(scenario, index)
        self.batch = FollowerBatch([self.agent], scenario.estimator["implementation"]) if stepped else None
        self.robot = index
        self.run_id = run_id
        self.leader = index - 1
        self._bearing, self._lead = topics.bearing(index), topics.cmd(index - 1)
        self._near = topics.topic("proximity", index)
        self.started = False  # has it had an input frame yet (a late joiner's first is at k > 0)

    def on_inputs(self, messages: dict[str, dict[str, Any]]) -> list[Message]:
        """The output frame for one input frame: bearing(k) and robot i-1's cmd(k-1), none at
        k = 0 (the robots were at rest before it)."""
        k, inputs = self.parse(messages)
        return output_frames(self.batch.step_arrays([inputs], k), [self.robot], self.run_id, k)[0]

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
        # none at k = 0; none either in a late joiner's first frame if its leader joined with it;
        # checked before any state changes (a refused frame leaves the node as it was)
        if (lead is None and k > 0 and self.started) or (lead is not None and (k == 0 or lead["tick"] != k - 1)):
            raise MessageError(f"tick {k} needs {lead_topic} of tick {k - 1}")
        if relinked:  # re-linked: the bearing is of another robot now, and so is the command
            self.leader, self._lead = leader, lead_topic
        self.started = True
        u_lead = (0.0, 0.0) if lead is None else (lead["v"], lead["omega"])
        for change in messages.get(topics.FORMATION, {}).get("followers", ()):
            if change["robot"] == self.robot:
                self.agent.set_setpoint(k, change["distance"], change["bearing"])
        if relinked:
            self.agent.relink(k)  # the batch restarts the filter from this tick's measurement
        return k, ((bearing["phi"], bearing["alpha"]), u_lead, proximity_reading(messages.get(self._near)))


def output_frames(out: BatchOutput, robots: list[int], run_id: str, k: int) -> list[list[Message]]:
    """Each follower's output frame of tick k, [cmd, estimate], for a FollowerBatch's outputs
    (rows of ``out`` are robots ``robots``): what a FollowerNode sends, the records of
    :func:`command_table` and :func:`estimate_table`."""
    cmds = command_table(run_id, k, None, robots, out).records()
    ests = estimate_table(out, robots, run_id, k).records()
    return [[c, e] for c, e in zip(cmds, ests, strict=True)]


#: An estimate's payload fields after run_id and tick (messages.Estimate), and those it may leave out.
_ESTIMATE_FIELDS = Estimate._FIELDS[len(columns.COMMON):]
_ESTIMATE_OPTIONAL = tuple(f.name for f in dataclasses.fields(Estimate) if f.default is None)


def estimate_table(out: BatchOutput, robots: list[int], run_id: str, k: int) -> columns.Table:
    """The estimates of tick k of a FollowerBatch's outputs ``out`` (rows: robots ``robots``,
    increasing) as a table (NaN excitation: the excitation does not run, left out)."""
    values = (out.estimate[:, 0], out.estimate[:, 1], out.estimate[:, 2], out.covariance.reshape(-1, 9),
              out.observability, out.excitation)
    return columns.Table("estimate", robots, {"run_id": run_id, "tick": k},
                         list(zip(_ESTIMATE_FIELDS, values, strict=True)), _ESTIMATE_OPTIONAL)


def command_arrays(commands: columns.Table) -> tuple[list[int], np.ndarray, set[int]]:
    """A commands table's robots, their (v, omega) (M, 2), and the robots whose safety layer
    overrode the formation command (a ``safety`` flag that is true)."""
    vw = np.column_stack([commands.column("v"), commands.column("omega")])
    return commands.robots, vw, {commands.robots[r] for r, flag in commands.flags("safety").items() if flag}


def command_table(run_id: str, k: int, lead: dict[str, Any] | None, robots: list[int], out: BatchOutput
                  ) -> columns.Table:
    """The commands of tick k as a table: the leader's (its payload ``lead``, or None) and
    those of a FollowerBatch's outputs ``out`` (rows: followers ``robots``), the records
    LeaderNode and output_frames send."""
    v, omega = out.v, out.omega
    optional: dict[str, Any] = {name: {} for name in Command._FIELDS[4:]}  # after run_id, tick, v, omega
    shift = 0
    if lead is not None:
        robots, shift = [1, *robots], 1
        v, omega = np.concatenate([[lead["v"]], v]), np.concatenate([[lead["omega"]], omega])
        for name in optional:
            if name in lead:
                optional[name] = {0: lead[name]}
    optional["safety"].update((r + shift, True) for r in np.flatnonzero(out.safety).tolist())
    fields: list[tuple[str, Any]] = [("v", v), ("omega", omega)]
    floats = []
    for name, values in optional.items():
        if values and isinstance(next(iter(values.values())), float):  # the leader's flow speed
            column = np.full(len(robots), np.nan)
            column[list(values)] = list(values.values())
            fields.append((name, column))
            floats.append(name)
        else:
            fields.append((name, values))
    return columns.Table("cmd", robots, {"run_id": run_id, "tick": k}, fields, tuple(floats))


#: The columns kinds a group's input frame never holds (it holds its members' bearings and their
#: leaders' commands).
_NOT_GROUP_INPUTS = frozenset(topics.COLUMNS) - {topics.BEARINGS, topics.COMMANDS}


class FollowerGroupNode:
    """Followers ``indices`` hosted together: their filters run as one batch (FollowerBatch,
    the scenario's estimator.implementation), their messages are those of a FollowerNode each.

    ``on_inputs`` takes the group's input frame: the members' bearings and their leaders'
    commands as tables (the bus's packed records: :meth:`on_tables`, which returns the
    commands and estimates as tables), or the union of the members' own input frames (their
    topics never overlap: the union of their output frames, in robot order); ``on_frames``
    takes one input frame per follower and gives one output frame per follower."""

    def __init__(self, scenario: Scenario, run_id: str, indices: list[int]) -> None:
        self.nodes = [FollowerNode(scenario, run_id, i, stepped=False) for i in indices]
        self.n = scenario.n_robots
        self.robots = list(indices)
        self.robot = self.robots[0]
        self.batch = FollowerBatch([node.agent for node in self.nodes], scenario.estimator["implementation"])
        self._near_position = {node._near: j for j, node in enumerate(self.nodes)}
        self._all = list(range(len(self.robots)))
        self._position = {robot: j for j, robot in enumerate(self.robots)}
        self._members = frozenset(self.robots)
        self._steady: tuple | None = None  # step_tables' view of the members (started, leaders, ...)

    def step_frames(self, frames: list[dict[str, dict[str, Any]] | None]) -> tuple[int, BatchOutput] | None:
        """(tick k, the batch's outputs) for one input frame per follower (None: not stepped);
        None if no follower has a frame."""
        parsed = [None if frame is None else node.parse(frame) for node, frame in zip(self.nodes, frames, strict=True)]
        ticks = {p[0] for p in parsed if p is not None}
        if not ticks:  # no member in the run this tick (all waiting to join, or lost)
            return None
        if len(ticks) != 1:
            raise MessageError(f"a group's input frames are of different ticks {sorted(ticks)}")
        k = ticks.pop()
        out = self.batch.step_arrays([None if p is None else p[1] for p in parsed], k)
        self._steady = None
        return k, out

    def step_tables(self, k: int, bearings: columns.Table, lead_commands: np.ndarray,
                    messages: dict[str, dict[str, Any]]) -> BatchOutput | None:
        """The batch's outputs of tick k taken from the tick's tables instead of the members'
        frames, in the steady case: every member in the run (those in the bearings table)
        started, none re-linked since the last tick, no formation message, every leader's
        command of the last tick there (then parsing the frames would change no member's
        state: the same outputs).  None otherwise: use :meth:`step_frames`.

        ``lead_commands``: (K, 2) the (v, omega) of tick k-1 by robot index, for every index
        up to the members' leaders' (NaN for none); ``messages``: the tick's other records by
        topic (the proximity readings)."""
        if self._steady is None:  # after a step from frames: what the members' state is now
            started, leaders = [node.started for node in self.nodes], [node.leader for node in self.nodes]
            relinked = {j: lead for j, lead in enumerate(leaders) if lead != self.robots[j] - 1}
            self._steady = (started, leaders, all(started), relinked, np.array(leaders, dtype=np.intp))
        started, leaders, all_started, relinked, lead_index = self._steady
        if k == 0 or topics.FORMATION in messages:
            return None
        if bearings.robots == self.robots:  # the usual case: every member in the run
            present = self._all
            if not all_started:
                return None
        else:  # some lost, or waiting to join
            present = [self._position.get(i, -1) for i in bearings.robots]
            if -1 in present or not all(started[j] for j in present):
                return None
            relinked = {r: leaders[j] for r, j in enumerate(present) if leaders[j] != self.robots[j] - 1}
            lead_index = lead_index[present]
        if bearings.flags("leader") != relinked:
            return None
        lead = lead_commands[lead_index]
        if np.isnan(lead).any():
            return None
        measured = np.column_stack([bearings.column("phi"), bearings.column("alpha")])
        near: list = [None] * len(present)
        for topic, message in messages.items():  # the few readings of this tick
            j = self._near_position.get(topic)
            if j is not None:
                r = j if present is self._all else present.index(j) if j in present else -1
                if r >= 0:
                    near[r] = proximity_reading(message)
        return self.batch.step_rows(present, measured, lead, near, k)

    def step_input_tables(self, k: int, bearings: columns.Table, last_commands: columns.Table | None,
                          messages: dict[str, dict[str, Any]]) -> BatchOutput:
        """The batch's outputs of tick k for the members in ``bearings`` (the tick's bearings
        of this group's members in the run), given the commands of tick k-1 (a table holding
        at least the members' leaders', None at k = 0) and the tick's other records by topic
        (formation, proximity): :meth:`step_tables`, or on a tick it declines, the members'
        frames made of the tables' records (:meth:`step_frames`)."""
        top = max([self.robots[-1], *(last_commands.robots if last_commands is not None else ())])
        lead_commands = np.full((top + 1, 2), np.nan)
        if last_commands is not None:
            robots, vw, _ = command_arrays(last_commands)
            lead_commands[robots] = vw
        out = self.step_tables(k, bearings, lead_commands, messages)
        if out is not None:
            return out
        frame = {**messages, **dict(bearings.records()), **dict(last_commands.records() if last_commands else ())}
        stepped = self.step_frames([frame if node._bearing in frame else None for node in self.nodes])
        return stepped[1] if stepped is not None else BatchOutput.empty()

    def on_tables(self, k: int, bearings: columns.Table, last_commands: columns.Table | None,
                  messages: dict[str, dict[str, Any]]) -> list[tuple[str, columns.Table]]:
        """The group's outputs of tick k as its commands and estimates tables, given its
        members' bearings and the last tick's commands (those of their leaders,
        :meth:`step_input_tables`; :meth:`refusal` says what the bus's frames must hold)."""
        out = self.step_input_tables(k, bearings, last_commands, messages)
        robots, run_id = [self.robots[j] for j in out.rows], self.nodes[0].run_id
        if not robots:
            return []
        return [(topics.COMMANDS, command_table(run_id, k, None, robots, out)),
                (topics.ESTIMATES, estimate_table(out, robots, run_id, k))]

    def on_frames(self, frames: list[dict[str, dict[str, Any]] | None]) -> list[list[Message] | None]:
        """One output frame per follower for one input frame per follower (in ``robots`` order);
        a follower without a frame (lost, in replay) is not stepped and gets None."""
        stepped = self.step_frames(frames)
        if stepped is None:
            return [None] * len(self.nodes)
        k, out = stepped
        robots, run_id = [self.robots[j] for j in out.rows], self.nodes[0].run_id
        frames_out: list[list[Message] | None] = [None] * len(self.nodes)
        for j, frame in zip(out.rows, output_frames(out, robots, run_id, k), strict=True):
            frames_out[j] = frame
        return frames_out

    def refusal(self, messages: dict[str, Any]) -> str | None:
        """Why an input frame (its messages by topic, checked) cannot be the world's for this
        group, on its tables alone, or None: bearings of robots not in the group, commands of
        robots the run has not or of another tick than the last, another columns kind."""
        bearings, last = messages.get(topics.BEARINGS), messages.get(topics.COMMANDS)
        if not _NOT_GROUP_INPUTS.isdisjoint(messages) or (last is not None and bearings is None):
            return "a group's input frame holds only bearings and commands as columns"
        if bearings is None:
            return None
        if not self._members.issuperset(bearings.robots):
            return f"bearings of robots outside the group {topics.group_stream(self.robots)}"
        if last is not None and last.robots[-1] > self.n:
            return f"commands of robots outside 1..{self.n}"
        if last is not None and last.common["tick"] != bearings.common["tick"] - 1:
            return f"tick {bearings.common['tick']} needs the commands of tick {bearings.common['tick'] - 1}"
        return None

    def on_inputs(self, messages: dict[str, Any]) -> list[Message] | list[tuple[str, columns.Table]]:
        """The group's output frame (every follower's records, robot order) for its input frame;
        a member without a bearing in it (not in the run yet) is not stepped.  An input frame
        with the bearings as a table (topics.BEARINGS, a packed record) gets the outputs as
        tables (:meth:`on_tables`)."""
        why = self.refusal(messages)
        if why is not None:
            raise MessageError(why)
        bearings = messages.get(topics.BEARINGS)
        if bearings is not None:
            others = {topic: m for topic, m in messages.items() if topic not in topics.COLUMNS}
            return self.on_tables(bearings.common["tick"], bearings, messages.get(topics.COMMANDS), others)
        frames = [messages if node._bearing in messages else None for node in self.nodes]
        return [m for out in self.on_frames(frames) if out is not None for m in out]
