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
        if np.hypot(x - self.goal[0], y - self.goal[1]) <= self.capture_radius:
            return LeaderCommand(0.0, 0.0, Status.ARRIVED, 0.0)
        u, w = (field or self.field).velocity(np.array([x, y]))
        speed = float(np.hypot(u, w))
        if speed < self.stagnation_speed:
            return LeaderCommand(0.0, 0.0, Status.STAGNATION, speed)
        error = wrap(np.arctan2(w, u) - theta)
        omega = float(np.clip(self.heading_gain * error, -self.max_turn_rate, self.max_turn_rate))
        v = min(speed, self.max_speed) * max(np.cos(error), 0.0)
        return LeaderCommand(float(v), omega, Status.RUNNING, speed)


def trace_streamline(field: PanelField, start: np.ndarray, goal: np.ndarray, capture_radius: float,
                     step: float = 0.25, max_length: float = 1.0e4,
                     stagnation_speed: float = 1e-3) -> np.ndarray:
    """The streamline through ``start``, traced by arc length with RK4, until it enters the
    goal's capture radius, reaches a stagnation point or exceeds ``max_length``.

    Returns the (K, 2) polyline (the leader's planned path, for plots and the viewer).
    """

    def direction(p: np.ndarray) -> np.ndarray | None:
        vel = field.velocity(p)
        speed = np.hypot(*vel)
        return None if speed < stagnation_speed else vel / speed

    points = [np.asarray(start, dtype=float)[:2]]
    for _ in range(int(max_length / step)):
        p = points[-1]
        if np.hypot(*(p - goal)) <= capture_radius:
            break
        k1 = direction(p)
        if k1 is None:
            break
        k2 = direction(p + 0.5 * step * k1)
        k3 = direction(p + 0.5 * step * k2) if k2 is not None else None
        k4 = direction(p + step * k3) if k3 is not None else None
        if k4 is None:
            break
        points.append(p + step / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))
    return np.array(points)
