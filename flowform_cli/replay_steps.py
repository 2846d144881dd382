"""Replay by steps: every tick of every node checked from the recorded tick before it, all
ticks of a run at once.

The tick-by-tick replay (replay.py, ``check_in_process``) re-runs each node from the start
and compares what it sends with the recording.  Most of a node's state is in what it sends,
so most of its step of tick k can be checked from the recording alone:

    world     pose(k) = Euler(pose(k-1), cmd(k-1))  and  bearing(k) = h(pose(k)) + noise(k)
    leader    cmd(k) = tracking law(pose(k))                       (no state)
    filters   (x, P)(k) = UKF step((x, P)(k-1), cmd(k-1), bearing(k))   (the estimate holds x, P)

If every tick passes, the tick-by-tick replay matches too, by induction: at tick 0 the
recorded state is the start, and where tick k-1's recorded outputs equal the replayed ones,
so does tick k's state.  The steps of all ticks are then independent, so each is one
vectorised or compiled call over (ticks x robots) instead of a call a tick.  The followers'
command half keeps state the recording does not hold (the excitation's window, the transient's
mode, the odometry heading): it runs through the ticks in one compiled call
(BatchedFormationControl.command_ticks), fed the recorded estimates and commands, from one
formation change to the next.  The rare parts use the nodes' own code on a node put in the
recorded state of its tick: the range sensors where a robot may see something, the safety
layers where a robot sensed something, the events, the plan.

The messages themselves: every columns message's first line and every clock message are
compared as bytes, the columns' floats bit for bit, their other fields (the leader's status,
safety flags) value for value and key for key; plan, events, formation changes and range
readings as decoded messages, each one exactly once.

It covers complete recordings of the panel leader with static obstacles and the compiled
filters (``estimator.implementation: batched``), with or without range readings, safety
overrides and formation changes.  For any other recording (moving obstacles, late joiners,
lost robots, a run stopped before its end) :func:`check_steps` says why it does not apply,
and for a recording that does not match it says which part: in both cases ``flowform replay``
runs the tick-by-tick replay, which names the first difference.  The two are tested to agree.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from flowform.agents import FollowerAgent
from flowform.follower_batch import FollowerBatch
from flowform.kinematics import relative_state, step_poses
from flowform.navigation import LeaderController, Status
from flowform.scenario import Scenario
from flowform.world import World
from flowform_protocol import codec, columns, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import Clock, Message, Proximity
from flowform_protocol.nodes import LeaderNode, WorldNode, proximity_reading
from flowform_protocol.recording import RawRecording
from flowform_protocol.spec import TABLE, robots_of


@dataclass(frozen=True)
class StepCheck:
    """What :func:`check_steps` found: ``matched`` True (every tick as recorded; ``compared``
    topic-ticks, counted as the tick-by-tick replay counts them), False (some tick is not,
    ``why`` says which part), or None (the recording is not one it covers, ``why``)."""

    matched: bool | None
    compared: int = 0
    why: str = ""


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two float arrays are equal bit for bit (NaN, a field left out, where NaN)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb)) and bool(
        np.array_equal(np.where(na, 0.0, a).view(np.int64), np.where(nb, 0.0, b).view(np.int64)))


class _MismatchError(Exception):
    """A part of the recording that the step check does not reproduce (its message)."""


def _expect(ok: bool, what: str) -> None:
    if not ok:
        raise _MismatchError(what)


def _not_covered(raw: RawRecording, scenario: Scenario) -> str:
    """Why the step check does not apply to this recording ("" if it does)."""
    n, ticks = raw.n_robots, raw.ticks
    per_tick = [topics.CLOCK, topics.POSES, topics.COMMANDS] + ([topics.BEARINGS, topics.ESTIMATES] if n > 1 else [])
    if raw.truncated:
        return "the recording is truncated"
    if ticks == 0:
        return "the recording has no tick"
    sensors = {topics.topic("proximity", i) for i in range(1, n + 1)}
    others = set(raw.raw) - set(per_tick) - sensors - {topics.PLAN, topics.EVENTS, topics.FORMATION}
    if others:
        return f"the recording has {sorted(others)[0]} messages"
    if any(len(raw.raw.get(topic, ())) != ticks for topic in per_tick):
        return "a per-tick topic does not have a message every tick"
    if len(raw.raw.get(topics.PLAN, ())) != 1:
        return "the recording does not have one plan"
    if scenario.motions():
        return "moving obstacles"
    if scenario.leader.get("planner", "panel") != "panel":
        return "the leader is not the panel planner"
    if n > 1 and scenario.estimator["implementation"] != "batched":
        return f"estimator.implementation is {scenario.estimator['implementation']}"
    if scenario.formation.get("late_join", 0):
        return "late joiners"
    return ""


def check_steps(raw: RawRecording, scenario: Scenario) -> StepCheck:
    """Check every tick of ``raw`` (its embedded scenario as it ran: ``scenario``) by steps
    (module docstring)."""
    why = _not_covered(raw, scenario)
    if why:
        return StepCheck(None, why=why)
    n, ticks = raw.n_robots, raw.ticks
    try:
        run = _Run.read(raw)
    except MessageError as exc:
        return StepCheck(False, why=f"a malformed message: {exc}")
    except _MismatchError as exc:
        return StepCheck(False, why=str(exc))
    if run is None:
        return StepCheck(None, why="a columns topic changes robots during the run")
    if not any(e["kind"] in _OUTCOMES for e in run.events):
        return StepCheck(None, why="the run did not end by its own outcome (stopped, or a fault)")
    try:
        _check_messages(raw, scenario, run.stacks)
        changes = _check_world(raw, scenario, run)
        lead_safety = _check_leader(raw, scenario, run)
        follower_safety = _check_followers(scenario, run, changes) if n > 1 else np.zeros((ticks, 0), dtype=bool)
        _check_flags(run, np.column_stack([lead_safety, follower_safety]))
        _check_events(raw, scenario, run, changes)
    except _MismatchError as exc:
        return StepCheck(False, why=str(exc))
    except np.linalg.LinAlgError:
        return StepCheck(False, why="a recorded filter state the filter cannot step from")
    except (ValueError, KeyError, IndexError, TypeError) as exc:  # a recording shaped unlike any run
        return StepCheck(None, why=f"an unexpected recording ({type(exc).__name__}: {exc})")
    per_tick = len(topics.world_outputs(n)) + len(topics.expected_outputs(1, 1)) + 2 * (n - 1)
    return StepCheck(True, ticks * per_tick + len(topics.expected_outputs(1, 0)) - len(topics.expected_outputs(1, 1)))


@dataclass
class _Run:
    """A recording's messages as the checks use them."""

    stacks: dict[str, columns.Stack]
    events: list[dict]
    plan: dict
    readings: dict[int, dict[int, dict]]  # tick -> robot -> its recorded proximity message
    formation: list[dict]                 # the recorded /formation messages
    poses: np.ndarray                     # (T, n, 3)
    vw: np.ndarray                        # (T, n, 2) the commands
    status: list                          # the leader's recorded status of each tick

    @classmethod
    def read(cls, raw: RawRecording) -> _Run | None:
        """The messages decoded (MessageError for a malformed one, _MismatchError for two range
        readings of one robot in one tick); None if a columns topic's robots change."""
        robots = range(1, raw.n_robots + 1)
        stacks = {kind: raw.stack(topic) for topic, kind in topics.COLUMNS.items() if topic in raw.raw}
        if any(stack is None for stack in stacks.values()):
            return None
        events = [codec.check("event", codec.decode(data)) for data in raw.raw.get(topics.EVENTS, [])]
        plan = codec.check("plan", codec.decode(raw.raw[topics.PLAN][0]))
        readings: dict[int, dict[int, dict]] = {}
        for i in robots:
            for data in raw.raw.get(topics.topic("proximity", i), []):
                message = codec.check("proximity", codec.decode(data))
                _expect(i not in readings.get(message["tick"], {}), f"two range readings of robot {i} in a tick")
                readings.setdefault(message["tick"], {})[i] = message
        formation = [codec.check("formation", codec.decode(data)) for data in raw.raw.get(topics.FORMATION, [])]
        pose, cmd = stacks["pose"].fields, stacks["cmd"].fields
        _expect({"x", "y", "theta"} <= set(pose) and {"v", "omega"} <= set(cmd), "pose or cmd: its fields")
        status = [c.get("status", {}).get(0) for c in stacks["cmd"].constants]
        return cls(stacks, events, plan, readings, formation, np.stack([pose["x"], pose["y"], pose["theta"]], axis=-1),
                   np.stack([cmd["v"], cmd["omega"]], axis=-1), status)

    def overridden(self, k: int) -> set[int]:
        """The robots whose safety layer overrode their command at tick k (none before tick 0)."""
        flags = self.stacks["cmd"].constants[k].get("safety", {}) if k >= 0 else {}
        return {r + 1 for r, flag in flags.items() if flag is True}


def _check_messages(raw: RawRecording, scenario: Scenario, stacks: dict[str, columns.Stack]) -> None:
    """The clock's messages and every columns message's first line, as bytes; the robots of
    each columns topic; fields that must be left out."""
    rid, tc, ticks, n = raw.run_id, scenario.tc, raw.ticks, raw.n_robots
    firsts = [codec.encode({"run_id": rid, "tick": k}) for k in range(ticks)]
    _expect(raw.raw[topics.CLOCK] == [codec.encode(Clock(rid, k, k * tc).record()[1]) for k in range(ticks)],
            "clock")
    for kind, stack in stacks.items():
        _expect(stack.first_lines == firsts, f"{kind}: run id or tick")
        _expect(stack.robots == robots_of(_SPECS[kind], n), f"{kind}: robots")
        need, may = _FLOATS[kind]  # the float fields each kind has (or may have) here
        _expect(need <= set(stack.fields) <= need | may, f"{kind}: its fields")
        if kind != "cmd":  # (the leader's status and the safety flags: _check_flags)
            _expect(all(not c for c in stack.constants), f"{kind}: a field that is not a float")
    if n > 1:
        _expect(stacks["estimate"].fields["covariance"].shape[-1] == 9, "estimate: covariance")


#: The spec of each message kind (its robots).
_SPECS = {spec.kind: spec for spec in TABLE}
#: The float fields each columns kind has in the recordings covered, and those it may leave out.
_FLOATS = {"pose": ({"t", "x", "y", "theta"}, set()), "bearing": ({"phi", "alpha"}, set()),
           "cmd": ({"v", "omega", "flow_speed"}, set()),
           "estimate": ({"rho", "phi", "alpha", "covariance", "observability"}, {"excitation"})}


def _check_world(raw: RawRecording, scenario: Scenario, run: _Run) -> dict[int, list[Message]]:
    """The world's steps: integration, bearings, range sensing, formation changes, the run
    going on up to the last tick.  Returns the formation changes: tick -> the tick's
    /formation message and event."""
    ticks, n, tc = raw.ticks, raw.n_robots, scenario.tc
    poses, vw = run.poses, run.vw
    _expect(_same(run.stacks["pose"].fields["t"], np.repeat((np.arange(ticks) * tc)[:, None], n, axis=1)), "pose: t")
    _expect(_same(poses[0], scenario.start_poses()), "pose: the start")
    _expect(_same(step_poses(poses[:-1], vw[:-1, :, 0], vw[:-1, :, 1], tc), poses[1:]), "pose: integration")
    world = World(scenario)
    if n > 1:  # each follower's bearing of robot i-1, with the noise of its stream
        _, phis, alphas = relative_state(poses[:, :-1], poses[:, 1:])
        phi, alpha = world.noisy(phis, alphas, world.noise_ahead(ticks).transpose(1, 0, 2))
        bearing = run.stacks["bearing"].fields
        _expect(_same(bearing["phi"], phi), "bearing: phi")
        _expect(_same(bearing["alpha"], alpha), "bearing: alpha")
    sensed = {}
    for k in np.flatnonzero(world.may_sense(poses)).tolist():  # the range sensors, where they may see
        world.poses, world.tick = poses[k], k
        seen = world.proximity()
        if seen:
            sensed[k] = {i: Proximity(i, raw.run_id, k, points.tolist(), velocities.tolist()).record()[1]
                         for i, (points, velocities) in seen.items()}
    _expect(sensed == run.readings, "proximity")
    changes = {}  # the formation changes (tick -> its messages), from the world's own bookkeeping
    node = WorldNode(scenario, raw.run_id)
    for k in range(ticks) if scenario.formation["schedule"] else ():
        messages = node.formation_messages(k)
        if messages:
            changes[k] = messages
    _expect([m for messages in changes.values() for topic, m in messages if topic == topics.FORMATION]
            == run.formation, "formation")
    # the run goes on before the last tick (World.check, given each tick's clearances)
    _expect(all(s in _STATUSES for s in run.status), "cmd: the leader's status")
    clear = world.clearances(poses[:-1, :, :2]).reshape(ticks - 1, n)
    _expect(all(world.check(k, Status(run.status[k]), clear[k]).status == Status.RUNNING for k in range(ticks - 1)),
            "the run ends before its last tick")
    return changes


_STATUSES = frozenset(s.value for s in Status)
#: The events that end a run by its outcome (the world's end of a run; not a fault).
_OUTCOMES = _STATUSES - {Status.RUNNING.value}


def _check_events(raw: RawRecording, scenario: Scenario, run: _Run, changes: dict[int, list[Message]]) -> None:
    """The events, tick by tick: at tick 0 the start, a formation change as it applies, each
    safety override as it starts, the end of the run; each from a world node (put in the
    recorded state of its tick)."""
    ticks = raw.ticks
    starting: dict[int, list[Message]] = {k: v for k, v in changes.items() if k > 0}
    starting[0] = WorldNode(scenario, raw.run_id).start_tick()  # (with tick 0's formation change)
    # the ticks whose finish has events: an override starts, the run ends
    finishing = {k for k in range(ticks - 1) if run.overridden(k) - run.overridden(k - 1)} | {ticks - 1}
    node = WorldNode(scenario, raw.run_id)
    expected = []
    for k in sorted(set(starting) | finishing):
        expected += [m for topic, m in starting.get(k, ()) if topic == topics.EVENTS]
        if k in finishing:  # the node put in the recorded state of tick k
            node.world.poses, node.world.tick, node.tick = run.poses[k].copy(), k, k
            node.overridden = run.overridden(k - 1)
            out = node.finish_tick_arrays(run.vw[k], run.overridden(k), Status(run.status[k]))
            expected += [m for topic, m in out if topic == topics.EVENTS]
            _expect(node.done == (k == ticks - 1), f"the end of the run at tick {k}")
    _expect(run.events == expected, "events")


def _check_flags(run: _Run, overridden: np.ndarray) -> None:
    """Every command's fields that are not floats, key for key: the leader's status (checked
    by _check_leader) and a ``safety: true`` exactly where the safety layer overrode it
    (``overridden``, (T, n))."""
    for k, constants in enumerate(run.stacks["cmd"].constants):
        expected = {"status": {0: run.status[k]}}
        rows = np.flatnonzero(overridden[k]).tolist()
        if rows:
            expected["safety"] = dict.fromkeys(rows, True)
        _expect(constants == expected and all(v is True for v in constants.get("safety", {}).values()),
                f"cmd: status or safety flags at tick {k}")


def _check_leader(raw: RawRecording, scenario: Scenario, run: _Run) -> np.ndarray:
    """The leader's tracking law at every recorded pose (its safety layer on the ticks it
    sensed something), and its plan (at tick 0).  Returns where its safety layer overrode
    its command, (T,)."""
    poses, stacks = run.poses, run.stacks
    node = LeaderNode(scenario, raw.run_id)
    first = {topics.pose(1): {"run_id": raw.run_id, "tick": 0, "t": 0.0,
                              **dict(zip(("x", "y", "theta"), poses[0, 0].tolist(), strict=True))}}
    _expect([m for topic, m in node.on_inputs(first) if topic == topics.PLAN] == [run.plan], "plan")
    ctrl = node.agent.controller
    _expect(isinstance(ctrl, LeaderController), "the leader's controller")
    v, omega, status, speed = ctrl.command_arrays(poses[:, 0])
    overridden = np.zeros(len(v), dtype=bool)
    for k, seen in run.readings.items():  # the safety layer: the leader's own step on these ticks
        if 1 in seen:
            cmd = node.agent.step(poses[k, 0], None, proximity_reading(seen[1]))
            v[k], omega[k], overridden[k] = cmd.v, cmd.omega, cmd.safety
    recorded = stacks["cmd"].fields
    _expect(_same(recorded["v"][:, 0], v), "cmd: the leader's v")
    _expect(_same(recorded["omega"][:, 0], omega), "cmd: the leader's omega")
    _expect(_same(recorded["flow_speed"][:, 0], speed), "cmd: the leader's flow speed")
    _expect(run.status == [s.value for s in status], "cmd: the leader's status")
    _expect(bool(np.isnan(recorded["flow_speed"][:, 1:]).all()), "cmd: a follower's flow speed")
    return overridden


def _check_followers(scenario: Scenario, run: _Run, changes: dict[int, list[Message]]) -> np.ndarray:
    """Every follower's filter step from its recorded state, then its command half through
    the ticks (module docstring; from each formation change on with its new setpoint), its
    safety layer on the ticks it sensed something.  Returns where that layer overrode a
    follower's command, (T, F)."""
    stacks = run.stacks
    est, bearing, vw = stacks["estimate"].fields, stacks["bearing"].fields, run.vw
    ticks, f = est["rho"].shape
    batch = FollowerBatch([FollowerAgent(scenario, i) for i in range(2, f + 2)], "batched")
    filters, control = batch.filters, batch.control  # (stepped at tick 0 by the batch itself)
    x = np.stack([est["rho"], est["phi"], est["alpha"]], axis=-1)  # (T, F, 3)
    P = est["covariance"].reshape(ticks, f, 3, 3)
    measured = np.stack([bearing["phi"], bearing["alpha"]], axis=-1)  # (T, F, 2)
    v, omega, observability, offset = (np.empty((ticks, f)) for _ in range(4))
    overridden = np.zeros((ticks, f), dtype=bool)
    # tick 0, as the run stepped it: each filter starts from its measurement (at rest before)
    for change in _setpoints(changes.get(0, ())):
        batch.agents[change["robot"] - 2].set_setpoint(0, change["distance"], change["bearing"])
    out = batch.step_rows(list(range(f)), measured[0], np.zeros((f, 2)), _readings(run, 0, f), 0)
    _expect(_same(x[0], out.estimate) and _same(P[0], out.covariance), "estimate: the start")
    v[0], omega[0], observability[0], offset[0], overridden[0] = (out.v, out.omega, out.observability,
                                                                   out.excitation, out.safety)
    if ticks > 1:
        step_x, step_P = filters.advance(x[:-1].reshape(-1, 3), P[:-1].reshape(-1, 3, 3),
                                         vw[:-1, :-1].reshape(-1, 2), vw[:-1, 1:].reshape(-1, 2),
                                         measured[1:].reshape(-1, 2))
        _expect(_same(step_x.reshape(ticks - 1, f, 3), x[1:]), "estimate: the filter's state")
        _expect(_same(step_P.reshape(ticks - 1, f, 3, 3), P[1:]), "estimate: the filter's covariance")
    # the command half from tick 1, given the leaders' and own commands of the tick before,
    # from one formation change to the next
    lead, own = vw[:-1, :-1], vw[:-1, 1:]  # (row k-1: the inputs of tick k)
    for a, b in itertools.pairwise(sorted({1, *changes, ticks} - {0})) if ticks > 1 else ():
        for change in _setpoints(changes.get(a, ())):
            batch.agents[change["robot"] - 2].set_setpoint(a, change["distance"], change["bearing"])
        v[a:b], omega[a:b], observability[a:b], offset[a:b] = control.command_ticks(
            x[a:b], lead[a - 1:b - 1], own[a - 1:b - 1], a)
    for k in run.readings.keys() - {0}:  # the safety layer, on the ticks a follower sensed something
        near = _readings(run, k, f)
        if any(reading is not None for reading in near):
            v[k], omega[k], overridden[k] = control.safety_layer(v[k], omega[k], near)
    _expect(_same(v, vw[:, 1:, 0]) and _same(omega, vw[:, 1:, 1]), "cmd: a follower's command")
    _expect(_same(observability, est["observability"]), "estimate: observability")
    _expect(_same(offset, est.get("excitation", np.full((ticks, f), np.nan))), "estimate: excitation")
    return overridden


def _readings(run: _Run, k: int, f: int) -> list:
    """The range readings of followers 2..f+1 at tick k (agents.Proximity, or None)."""
    seen = run.readings.get(k, {})
    return [proximity_reading(seen[i]) if i in seen else None for i in range(2, f + 2)]


def _setpoints(messages: list[Message]) -> list[dict]:
    """The followers' changes of a tick's formation messages (WorldNode.formation_messages)."""
    return [change for topic, m in messages if topic == topics.FORMATION for change in m["followers"]]
