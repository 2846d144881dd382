"""Pre-flight check: does the leader's streamline reach the goal, and in time?

The leader steers along the field's direction (navigation.py), so where it ends up is where
the streamline through its start ends.  Tracing that streamline takes a fraction of a second;
a run finds the same out only after ``duration`` of simulated time.  :func:`preflight` traces
it with :func:`~flowform.navigation.trace_streamline` and names one cause
(:attr:`Preflight.cause`):

``reaches_goal``  it enters the capture radius, and the leader needs at most ``duration``;
``too_slow``      it does, but the leader needs longer than ``duration`` along it;
``misses_goal``   it leaves the map (the box around start, goal, source, sink and obstacles,
                  grown by its diagonal on every side) without coming near the goal;
``circles``       it stays on the map but has not reached the goal after ``max_length``;
``stagnation``    it ends at a stagnation point, V = 0 (or |V| < leader.stagnation_speed);
``sink``          it ends in the sink, which is not at the goal.

Every cause but the first comes with a one-line diagnosis ``<file>: <key>: <cause>: <fix>``,
as scenario errors are written.  ``too_slow`` is not refused (:attr:`Preflight.refused`): a run
cut short on purpose (``--duration 5``) is legitimate and ends by time-out as asked.

The figures behind the diagnoses, for a sink of strength mu (volume flux, m^2/s) in a uniform
stream of speed U:

* **time along the streamline**: the leader drives at c = min(|V|, max_speed) (slower while it
  turns), so it needs T = integral ds / c(s); the trapezoidal rule over the traced polyline.
* **width of stream a sink swallows**: far upstream, the fluid that ends in the sink is what
  crosses a width w at speed U, and the flux through it is mu, so U w = mu and w = mu / U,
  mu / (2 U) either side of the sink's axis.
* **the sink strength that would catch the streamline**: with the sink at the origin and the
  stream along +x, psi = U y - mu theta / (2 pi) (theta in [0, pi] from the downstream axis).
  The dividing streamline psi = 0 through the stagnation point (mu / (2 pi U), 0) is
  y = mu theta / (2 pi U), which tends to mu / (2 U) upstream, as above; the fluid inside it
  ends in the sink.  A point at (r, theta) is inside for mu > 2 pi U r sin(theta) / theta.  On
  the downstream axis (theta -> 0) that is mu > 2 pi U r: the sink's pull mu / (2 pi r) must
  beat the stream.  We evaluate it at the start (a missed goal) or at the stagnation point;
  the source and the obstacles shift the exact figure a little.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowform import fpmath as fm
from flowform.agents import NavigationPlan
from flowform.navigation import Streamline, StreamlineEnd, build_field, trace_streamline
from flowform.panel import PanelField
from flowform.scenario import Scenario, ScenarioError

REACHES_GOAL, TOO_SLOW = "reaches_goal", "too_slow"
MISSES_GOAL, CIRCLES, STAGNATION, SINK = "misses_goal", "circles", "stagnation", "sink"
#: leader.planner is not the panel method: there is no streamline to check (flowform/apf.py)
NOT_CHECKED = "not_checked"

#: the trace's own floor for |V| (navigation.trace_streamline's default): a lower leader
#: threshold must not let the pre-flight trace run on where the leader's plan stops
TRACE_STAGNATION_SPEED = 1e-3
#: a free stream within this angle of the start -> goal line counts as aimed at the goal, rad
AIMED = math.radians(1.0)


class PreflightError(ScenarioError):
    """The leader's streamline does not reach the goal; the message is the one-line diagnosis."""


@dataclass(frozen=True)
class Preflight:
    """The outcome of :func:`preflight`; ``message`` is one line in every case."""

    cause: str
    message: str
    streamline: Streamline
    closest_approach: float     # m, from the streamline to the goal
    time_needed: float | None   # s along the streamline, when it reaches the goal
    field: PanelField | None

    @property
    def ok(self) -> bool:
        return self.cause == REACHES_GOAL

    @property
    def refused(self) -> bool:
        """Whether a run must not start: the leader cannot reach the goal at all."""
        return self.cause not in (REACHES_GOAL, TOO_SLOW, NOT_CHECKED)

    @property
    def plan(self) -> NavigationPlan | None:
        """The leader's plan, when this trace is it.  A trace that reached the goal was not cut
        short by the extra stops (map, reversal), so it equals the leader's own, bit for bit."""
        if self.streamline.end != StreamlineEnd.GOAL:
            return None
        return NavigationPlan(self.field, self.streamline.points)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``flowform panels --json``)."""
        return {"ok": self.ok, "cause": self.cause, "message": self.message,
                "path_length": self.streamline.length, "closest_approach": self.closest_approach,
                "time_needed": self.time_needed}


def map_bounds(scenario: Scenario, field: PanelField) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner of the map: the box around start, goal, source, sink and every
    panel node, grown on every side by its diagonal (at least 10 m).  A streamline that leaves
    it is far from everything that could still turn it towards the goal."""
    flow, lead = scenario.flow, scenario.leader
    points = [lead["start"][:2], lead["goal"], flow["source"]["position"], flow["sink"]["position"]]
    nodes = np.vstack([np.array(points, dtype=float), field.vortex_points.reshape(-1, 2)])
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    pad = max(float(fm.hypot(*(hi - lo))), 10.0)
    return lo - pad, hi + pad


def preflight(scenario: Scenario, field: PanelField | None = None) -> Preflight:
    """Trace the leader's streamline and diagnose it (module docstring)."""
    lead = scenario.leader
    field = build_field(scenario) if field is None else field
    start, goal = np.array(lead["start"][:2], dtype=float), np.array(lead["goal"], dtype=float)
    line = trace_streamline(field, start, goal, lead["capture_radius"],
                            stagnation_speed=max(lead["stagnation_speed"], TRACE_STAGNATION_SPEED),
                            bounds=map_bounds(scenario, field), stop_on_reversal=True)
    closest = float(np.min(fm.hypot(*(line.points - goal).T)))
    time_needed = _time_along(field, line.points, lead["max_speed"]) if line.end == StreamlineEnd.GOAL else None
    cause, message = _diagnose(scenario, line, closest, time_needed)
    return Preflight(cause, message, line, closest, time_needed, field)


def require_reachable(scenario: Scenario) -> Preflight:
    """:func:`preflight`, raising :class:`PreflightError` when a run must not start.  An APF
    leader is not checked: its failures (local minima) are what a campaign measures."""
    if scenario.leader.get("planner", "panel") != "panel":
        lead = scenario.leader
        start, goal = np.array(lead["start"][:2], dtype=float), np.array(lead["goal"], dtype=float)
        return Preflight(NOT_CHECKED, f"{scenario.origin}: leader.planner: {lead['planner']}: the pre-flight check "
                         "traces the panel leader's streamline only; this run is not checked",
                         Streamline(start[None], StreamlineEnd.LENGTH), float(fm.hypot(*(goal - start))), None, None)
    check = preflight(scenario)
    if check.refused:
        raise PreflightError(check.message)
    return check


def _time_along(field: PanelField, points: np.ndarray, max_speed: float) -> float:
    """T = integral ds / min(|V|, max_speed) over the polyline (trapezoidal rule)."""
    pace = 1.0 / np.minimum(fm.hypot(*field.velocity(points).T), max_speed)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return float(np.sum(steps * 0.5 * (pace[1:] + pace[:-1])))


def _diagnose(scenario: Scenario, line: Streamline, closest: float,
              time_needed: float | None) -> tuple[str, str]:
    origin, lead, flow = scenario.origin, scenario.leader, scenario.flow
    goal = np.array(lead["goal"], dtype=float)
    sink = np.array(flow["sink"]["position"], dtype=float)
    speed = float(fm.hypot(*flow["free_stream"]))
    strength = flow["sink"]["strength"]
    last = line.points[-1]
    length = line.length
    if line.end == StreamlineEnd.GOAL:
        duration = scenario.duration
        if time_needed <= duration:
            return REACHES_GOAL, (f"{origin}: the streamline from the start reaches the goal after {length:.0f} m, "
                                  f"in about {time_needed:.0f} s at the leader's speed (duration {duration:g} s)")
        return TOO_SLOW, (f"{origin}: duration: the streamline reaches the goal after {length:.0f} m, but at the "
                          f"leader's speed along it, min(|V|, max_speed), that takes about {time_needed:.0f} s, more "
                          f"than duration = {duration:g} s: raise duration to > {math.ceil(time_needed * 1.1)} "
                          "or leader.max_speed")
    gap = float(fm.hypot(*(last - goal)))
    sink_at_goal = fm.hypot(*(sink - goal)) <= lead["capture_radius"]
    if line.end == StreamlineEnd.STAGNATION and fm.hypot(*(last - sink)) < 1.0 and not sink_at_goal:
        return SINK, (f"{origin}: flow.sink.position: the streamline ends in the sink at ({sink[0]:g}, {sink[1]:g}), "
                      f"{gap:.1f} m from the goal: put the sink at the goal "
                      f"(flow.sink.position: [{goal[0]:g}, {goal[1]:g}])")
    if line.end == StreamlineEnd.STAGNATION:
        return STAGNATION, (f"{origin}: flow.free_stream: the streamline from the start ends at a stagnation point "
                            f"at ({last[0]:.1f}, {last[1]:.1f}), {gap:.1f} m from the goal, where the flow cancels "
                            f"out: {_fixes(scenario, last)}")
    if speed > 0.0:
        width = (f"the sink swallows a stream only strength / speed = {strength:g} / {speed:.3g} = "
                 f"{strength / speed:.1f} m wide ({strength / (2.0 * speed):.1f} m either side)")
    else:
        width = "with no free stream the sink swallows at most its own strength of the source's flux"
    start = np.array(lead["start"][:2], dtype=float)
    if line.end == StreamlineEnd.LEFT_MAP:
        return MISSES_GOAL, (f"{origin}: flow.free_stream: the streamline from the start passes {closest:.1f} m from "
                             f"the goal and leaves the map at ({last[0]:.0f}, {last[1]:.0f}), but {width}: "
                             f"{_fixes(scenario, start)}")
    return CIRCLES, (f"{origin}: flow.free_stream: the streamline from the start has not reached the goal after "
                     f"{length:.0f} m (it circles on the map, {closest:.1f} m from the goal at best): "
                     f"{_fixes(scenario, start)}")


def catching_strength(stream: np.ndarray, sink: np.ndarray, point: np.ndarray) -> float:
    """The sink strength above which the fluid at ``point`` ends in the sink, for a sink in a
    uniform ``stream`` alone: 2 pi U r sin(theta) / theta (module docstring)."""
    speed = float(fm.hypot(*stream))
    rel = np.asarray(point, dtype=float) - sink
    r = float(fm.hypot(*rel))
    if speed == 0.0 or r == 0.0:
        return 0.0
    # from the downstream axis; atan2 keeps theta near pi exact, where acos(cos) would not
    cross, along = float(rel[0] * stream[1] - rel[1] * stream[0]), float(rel[0] * stream[0] + rel[1] * stream[1])
    theta = fm.arctan2(abs(cross), along)
    return 2.0 * math.pi * speed * r * (fm.sin(theta) / theta if theta > 0.0 else 1.0)


def _fixes(scenario: Scenario, where: np.ndarray) -> str:
    """What would let the streamline through ``where`` reach the goal, as 'A or B or C'."""
    lead, flow = scenario.leader, scenario.flow
    start, goal = np.array(lead["start"][:2], dtype=float), np.array(lead["goal"], dtype=float)
    stream = np.array(flow["free_stream"], dtype=float)
    sink = np.array(flow["sink"]["position"], dtype=float)
    speed = float(fm.hypot(*stream))
    towards = goal - start
    angle = abs(math.remainder(fm.arctan2(stream[1], stream[0]) - fm.arctan2(towards[1], towards[0]), math.tau))
    fixes = []
    if speed == 0.0 or angle > AIMED:
        fixes.append(f"aim the free stream at the goal (flow.free_stream: {{speed: {speed or 1.0:.3g}, toward: goal}})")
    behind = np.array(flow["source"]["position"], dtype=float) - start
    if float(behind[0] * towards[0] + behind[1] * towards[1]) > 0.0 and flow["source"]["strength"] > 0.0:
        fixes.append("move flow.source.position behind the start")  # it pushes the leader back
    if fm.hypot(*(sink - goal)) > lead["capture_radius"]:
        fixes.append(f"put the sink at the goal (flow.sink.position: [{goal[0]:g}, {goal[1]:g}])")
    else:
        needed = catching_strength(stream, sink, where)
        if needed > flow["sink"]["strength"]:
            fixes.append(f"raise flow.sink.strength to > {math.ceil(needed)}")
    return " or ".join(fixes) or "move the obstacles off the streamline, or the goal onto it"
