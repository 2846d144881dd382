"""The co-simulation's participants as pure message-in / message-out steps.

Each node turns the messages it receives in a tick into the messages it sends, as
``(topic, payload)`` pairs with the payloads of ``protocol/schemas``.  The in-process runner
calls them directly; each service wraps exactly one of them around a bus session.  Because the
nodes hold all the algorithmic state and nothing else, both produce the same messages.

Time model: see :mod:`flowform.world`.
"""

from __future__ import annotations

from typing import Any

from flowform.agents import FollowerAgent, LeaderAgent
from flowform.navigation import Status
from flowform.scenario import Scenario
from flowform.world import Outcome, World
from flowform_protocol import topics

Message = tuple[str, dict[str, Any]]


class WorldNode:
    """Clock master: publishes poses and measurements, integrates commands, ends the run."""

    def __init__(self, scenario: Scenario, run_id: str) -> None:
        self.world = World(scenario)
        self.run_id = run_id
        self.tc = scenario.tc
        self.n = scenario.n_robots
        self.tick = 0
        self.outcome = Outcome(Status.RUNNING, 0, "")

    def start_tick(self) -> list[Message]:
        """Step 1 of tick k: clock, true poses, noisy bearings (plus a start event at k=0)."""
        k, t, rid = self.tick, self.tick * self.tc, self.run_id
        out: list[Message] = [(topics.CLOCK, {"run_id": rid, "tick": k, "t": t})]
        for i, (x, y, th) in enumerate(self.world.poses, start=1):
            out.append((topics.pose(i), {"run_id": rid, "tick": k, "t": t, "x": float(x), "y": float(y),
                                         "theta": float(th)}))
        for i, (phi, alpha) in enumerate(self.world.measure(), start=2):
            out.append((topics.bearing(i), {"run_id": rid, "tick": k, "phi": float(phi), "alpha": float(alpha)}))
        if k == 0:
            out.append(self.event("info", "start", f"{self.n} robots, tc={self.tc:g} s"))
        return out

    def finish_tick(self, commands: dict[int, dict[str, Any]]) -> list[Message]:
        """Step 3 of tick k, given every robot's command payload: end or integrate."""
        lead = commands[1]
        self.outcome = self.world.check(self.tick, Status(lead.get("status", "running")))
        if self.outcome.status != Status.RUNNING:
            level = "info" if self.outcome.status == Status.ARRIVED else "error"
            return [self.event(level, self.outcome.status.value, self.outcome.message)]
        self.world.advance([(commands[i]["v"], commands[i]["omega"]) for i in range(1, self.n + 1)])
        self.tick += 1
        return []

    @property
    def done(self) -> bool:
        return self.outcome.status != Status.RUNNING

    def event(self, level: str, kind: str, message: str, source: str = "world", tick: int | None = None) -> Message:
        """An /events message of ``tick`` (default: the current tick)."""
        k = self.tick if tick is None else tick
        return (topics.EVENTS, {"run_id": self.run_id, "tick": k, "t": k * self.tc,
                                "level": level, "kind": kind, "source": source, "message": message})


class LeaderNode:
    """Robot 1: receives its true pose, sends its command (and its plan at tick 0)."""

    def __init__(self, scenario: Scenario, run_id: str) -> None:
        self.agent = LeaderAgent(scenario)
        self.run_id = run_id

    def on_tick(self, pose: dict[str, Any]) -> list[Message]:
        k = pose["tick"]
        cmd = self.agent.step((pose["x"], pose["y"], pose["theta"]))
        out: list[Message] = [(topics.cmd(1), {"run_id": self.run_id, "tick": k, "v": cmd.v, "omega": cmd.omega,
                                               "status": cmd.status.value, "flow_speed": cmd.flow_speed})]
        if k == 0:
            plan = self.agent.plan
            out.append((topics.PLAN, {
                "run_id": self.run_id, "tick": 0,
                "condition_number": plan.field.condition_number,
                "strengths": [float(g) for g in plan.field.strengths],
                "streamline": [[float(x), float(y)] for x, y in plan.streamline],
            }))
        return out


class FollowerNode:
    """Robot i >= 2: receives its bearing of tick k and its leader's command of tick k-1."""

    def __init__(self, scenario: Scenario, run_id: str, index: int) -> None:
        if not 2 <= index <= scenario.n_robots:
            raise ValueError(f"follower index {index} outside 2..{scenario.n_robots}")
        self.agent = FollowerAgent(scenario, index)
        self.index = index
        self.run_id = run_id

    def on_tick(self, bearing: dict[str, Any], leader_cmd: dict[str, Any] | None) -> list[Message]:
        """``leader_cmd`` is robot i-1's command payload of tick k-1 (None at tick 0)."""
        k = bearing["tick"]
        u_lead = (0.0, 0.0) if leader_cmd is None else (leader_cmd["v"], leader_cmd["omega"])
        out = self.agent.step((bearing["phi"], bearing["alpha"]), u_lead)
        rho, phi, alpha = (float(c) for c in out.estimate)
        return [
            (topics.cmd(self.index), {"run_id": self.run_id, "tick": k, "v": out.v, "omega": out.omega}),
            (topics.estimate(self.index), {"run_id": self.run_id, "tick": k, "rho": rho, "phi": phi, "alpha": alpha,
                                           "covariance": [float(c) for c in out.covariance.ravel()],
                                           "observability": out.observability}),
        ]
