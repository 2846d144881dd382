"""Leader navigation: follow the panel-method field from start to goal.

The leader is a unicycle (x, y, theta; inputs v, omega).  At its position p the field gives a
velocity V(p) (panel.py, Eq. 11).  The tracking law is

    theta_d = atan2(V_y, V_x)                       direction of the local streamline
    e       = wrap(theta_d - theta)                 heading error
    omega   = clip(k_theta * e, +-max_turn_rate)
    v       = min(|V(p)|, max_speed) * max(cos e, 0)

Bounding the field: |V| is unbounded next to a vortex, the source and the sink; the speed
command takes ``min(|V|, max_speed)``, so only the field's *direction* is used where it is
large, and the turn rate is clipped.  ``cos e`` slows the robot while it turns towards the
streamline and stops it from driving against the flow.

The run ends with one of :class:`Status`: ``arrived`` within ``capture_radius`` of the goal,
``stagnation`` where |V| < ``stagnation_speed`` away from the goal (a stagnation point of the
potential flow, where the streamline stops), and, decided by the world, ``collision`` or
``timeout``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from flowform import fpmath as fm
from flowform.conventions import wrap
from flowform.obstacles import Obstacle
from flowform.panel import PanelField
from flowform.scenario import Scenario


class Status(enum.StrEnum):
    RUNNING = "running"
    ARRIVED = "arrived"
    STAGNATION = "stagnation"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    LOCAL_MINIMUM = "local_minimum"  # the APF leader is trapped (flowform/apf.py)


def _dot2(a: np.ndarray, b: np.ndarray) -> float:
    """a . b of two 2-vectors, in this order (numpy's dot is BLAS's, whose rounding depends on the CPU)."""
    return float(a[0] * b[0] + a[1] * b[1])


def build_field(scenario: Scenario, obstacles: list[Obstacle] | None = None) -> PanelField:
    """The navigation field of a scenario: free stream, source at the start side, sink at
    the goal, and one lumped-vortex boundary per (inflated) obstacle."""
    obstacles = scenario.obstacles() if obstacles is None else obstacles
    flow = scenario.flow
    return PanelField(
        [ob.boundary for ob in obstacles],
        free_stream=tuple(flow["free_stream"]),
        sources=[(tuple(flow["source"]["position"]), flow["source"]["strength"])],
        sinks=[(tuple(flow["sink"]["position"]), flow["sink"]["strength"])],
    )


@dataclass
class LeaderCommand:
    v: float
    omega: float
    status: Status
    flow_speed: float
    safety: bool = False  # the safety layer overrode the tracking law's command


class LeaderController:
    """The tracking law above, for one scenario's leader parameters and field."""

    def __init__(self, scenario: Scenario, field: PanelField) -> None:
        lead = scenario.leader
        self.field = field
        self.goal = np.array(lead["goal"], dtype=float)
        self.max_speed = lead["max_speed"]
        self.max_turn_rate = lead["max_turn_rate"]
        self.heading_gain = lead["heading_gain"]
        self.capture_radius = lead["capture_radius"]
        self.stagnation_speed = lead["stagnation_speed"]

    def command(self, pose: np.ndarray, field: PanelField | None = None) -> LeaderCommand:
        """(v, omega) for the pose (x, y, theta), and whether the run goes on; ``field``
        replaces the planned field for this tick (moving obstacles)."""
        x, y, theta = pose
        if fm.hypot(x - self.goal[0], y - self.goal[1]) <= self.capture_radius:
            return LeaderCommand(0.0, 0.0, Status.ARRIVED, 0.0)
        u, w = (field or self.field).velocity(np.array([x, y]))
        speed = float(fm.hypot(u, w))
        if speed < self.stagnation_speed:
            return LeaderCommand(0.0, 0.0, Status.STAGNATION, speed)
        v, omega = track(u, w, speed, theta, self.heading_gain, self.max_turn_rate, self.max_speed)
        return LeaderCommand(v, omega, Status.RUNNING, speed)

    def command_arrays(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Status], np.ndarray]:
        """:meth:`command` at M poses (M, 3) at once, in the planned field: (v, omega, status,
        flow speed), each (M,).  The same branches on arrays, with the field evaluated one
        point at a time as :meth:`command` does (a block of points is summed in another order),
        so each row has the bits of its own call (tested): replay checks a run's leader with it."""
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        x, y, theta = p[:, 0], p[:, 1], p[:, 2]
        arrived = fm.hypot(x - self.goal[0], y - self.goal[1]) <= self.capture_radius
        uw = np.zeros((len(p), 2))
        for k in np.flatnonzero(~arrived).tolist():
            uw[k] = self.field.velocity(np.array([x[k], y[k]]))
        speed = fm.hypot(uw[:, 0], uw[:, 1])
        stagnant = ~arrived & (speed < self.stagnation_speed)
        v, omega = track_arrays(uw[:, 0], uw[:, 1], speed, theta, self.heading_gain, self.max_turn_rate,
                                self.max_speed)
        stop = arrived | stagnant
        status = [Status.ARRIVED if a else Status.STAGNATION if s else Status.RUNNING
                  for a, s in zip(arrived.tolist(), stagnant.tolist(), strict=True)]
        return np.where(stop, 0.0, v), np.where(stop, 0.0, omega), status, np.where(arrived, 0.0, speed)


def track(u: float, w: float, speed: float, theta: float, heading_gain: float, max_turn_rate: float,
          max_speed: float) -> tuple[float, float]:
    """The tracking law of the module docstring on one field sample V = (u, w), |V| = ``speed``,
    for heading ``theta``: (v, omega).  The panel leader and the APF baseline (apf.py) share it."""
    v, omega = track_arrays(u, w, speed, theta, heading_gain, max_turn_rate, max_speed)
    return float(v), float(omega)


def track_arrays(u: np.ndarray, w: np.ndarray, speed: np.ndarray, theta: np.ndarray, heading_gain: float,
                 max_turn_rate: float, max_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`track` element-wise on arrays of field samples (or on floats, which :func:`track`
    passes): (v, omega)."""
    error = wrap(fm.arctan2(w, u) - theta)
    omega = np.clip(heading_gain * error, -max_turn_rate, max_turn_rate)
    return np.minimum(speed, max_speed) * np.maximum(fm.cos(error), 0.0), omega


class StreamlineEnd(enum.StrEnum):
    """Why :func:`trace_streamline` stopped."""

    GOAL = "goal"              # entered the goal's capture radius
    STAGNATION = "stagnation"  # |V| fell below stagnation_speed, or the path turned back on itself
    LEFT_MAP = "left_map"      # left ``bounds``
    LENGTH = "length"          # traced ``max_length`` without any of the above


@dataclass(frozen=True)
class Streamline:
    """A traced streamline: the (K, 2) polyline and why it ends."""

    points: np.ndarray
    end: StreamlineEnd

    @property
    def length(self) -> float:
        """Arc length, m (the sum of the polyline's segments)."""
        return float(np.sum(np.linalg.norm(np.diff(self.points, axis=0), axis=1)))


def trace_streamline(field: PanelField, start: np.ndarray, goal: np.ndarray, capture_radius: float,
                     step: float = 0.25, max_length: float = 1.0e4, stagnation_speed: float = 1e-3,
                     bounds: tuple[np.ndarray, np.ndarray] | None = None,
                     stop_on_reversal: bool = False) -> Streamline:
    """The streamline through ``start``, traced by arc length with RK4, until it enters the
    goal's capture radius, reaches a stagnation point, leaves ``bounds`` (lower, upper
    corner) or exceeds ``max_length``.

    With unit directions d = V / |V| the trace steps over a stagnation point of a saddle
    instead of stopping in it (|V| vanishes only at the point itself), and then swings back and
    forth around it.  ``stop_on_reversal`` stops where a step points against the previous one
    (their dot product < 0).  Steps of length h along an arc of radius R turn by h / R each, so
    a smooth streamline would need R < 2 h / pi for that: away from a vortex it means a
    stagnation point was crossed.
    The leader's plan uses neither ``bounds`` nor ``stop_on_reversal``; either one only cuts a
    trace short, so a trace that reaches the goal is the same, bit for bit, with or without them.
    """

    def direction(p: np.ndarray) -> np.ndarray | None:
        vel = field.velocity(p)
        speed = fm.hypot(*vel)
        return None if speed < stagnation_speed else vel / speed

    points = [np.asarray(start, dtype=float)[:2]]
    end = StreamlineEnd.LENGTH
    for _ in range(int(max_length / step)):
        p = points[-1]
        if fm.hypot(*(p - goal)) <= capture_radius:
            end = StreamlineEnd.GOAL
            break
        if bounds is not None and (np.any(p < bounds[0]) or np.any(p > bounds[1])):
            end = StreamlineEnd.LEFT_MAP
            break
        k1 = direction(p)
        if k1 is None:
            end = StreamlineEnd.STAGNATION
            break
        k2 = direction(p + 0.5 * step * k1)
        k3 = direction(p + 0.5 * step * k2) if k2 is not None else None
        k4 = direction(p + step * k3) if k3 is not None else None
        if k4 is None:
            end = StreamlineEnd.STAGNATION
            break
        nxt = p + step / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if stop_on_reversal and len(points) > 1 and _dot2(nxt - p, p - points[-2]) < 0.0:
            end = StreamlineEnd.STAGNATION
            break
        points.append(nxt)
    else:  # the last step may have entered the capture radius
        if fm.hypot(*(points[-1] - goal)) <= capture_radius:
            end = StreamlineEnd.GOAL
    return Streamline(np.array(points), end)
