"""Prescribed rigid motion of obstacles (translation only).

A moving obstacle keeps its shape and orientation; its outline, fitted shape and panel
boundary at time t are those of t = 0 shifted by the displacement d(t), and every point of
it moves with the body velocity V_b(t) = d'(t).  Motions (scenario key ``obstacles[].motion``):

* ``{type: velocity, velocity: [u, v]}``                 d(t) = V t
* ``{type: waypoints, points: [[x, y], ...], speed: s, loop: false}``
  the obstacle's reference point (its outline's centroid at t = 0) travels from where it
  starts through the waypoints in order at constant speed s; with ``loop: true`` it returns
  to its start and repeats (a closed periodic path), otherwise it stops at the last one.

d(t) is evaluated from t itself, never accumulated, so the world, the leader and replay get
the same bits at every tick whatever happened before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flowform import fpmath as fm


@dataclass(frozen=True)
class Motion:
    """A translation d(t) of an obstacle whose reference point starts at ``origin``.

    ``path`` holds the polyline the reference point follows (the first point is ``origin``),
    ``cumulative`` its arc length at each vertex; a constant-velocity motion has no path."""

    origin: np.ndarray
    velocity: np.ndarray | None = None
    path: np.ndarray | None = None
    cumulative: np.ndarray | None = None
    speed: float = 0.0
    loop: bool = False

    def displacement(self, t: float) -> tuple[float, float]:
        """d(t), m."""
        if self.velocity is not None:
            return float(self.velocity[0] * t), float(self.velocity[1] * t)
        p = self._point(t)
        return float(p[0] - self.origin[0]), float(p[1] - self.origin[1])

    def velocity_at(self, t: float) -> tuple[float, float]:
        """V_b(t) = d'(t), m/s (the velocity of the leg travelled at t; zero once stopped)."""
        if self.velocity is not None:
            return float(self.velocity[0]), float(self.velocity[1])
        s = self._arc(t)
        total = self.cumulative[-1]
        if total == 0.0 or (not self.loop and s >= total):
            return 0.0, 0.0
        leg = min(int(np.searchsorted(self.cumulative, s, side="right")) - 1, len(self.path) - 2)
        direction = self.path[leg + 1] - self.path[leg]
        unit = direction / fm.hypot(*direction)
        return float(self.speed * unit[0]), float(self.speed * unit[1])

    def _arc(self, t: float) -> float:
        s = self.speed * t
        total = self.cumulative[-1]
        if self.loop and total > 0.0:
            return s % total
        return min(s, total)

    def _point(self, t: float) -> np.ndarray:
        s = self._arc(t)
        return np.array([np.interp(s, self.cumulative, self.path[:, 0]),
                         np.interp(s, self.cumulative, self.path[:, 1])])


def reference_point(outline: np.ndarray) -> np.ndarray:
    """The point whose pose an obstacle reports: the mean of its outline points at t = 0."""
    return np.asarray(outline, dtype=float).mean(axis=0)


def build_motion(spec: dict[str, Any], outline: np.ndarray) -> Motion:
    """The :class:`Motion` of a validated ``obstacles[].motion`` mapping."""
    origin = reference_point(outline)
    if spec["type"] == "velocity":
        return Motion(origin, velocity=np.array(spec["velocity"], dtype=float))
    points = [origin] + [np.array(p, dtype=float) for p in spec["points"]]
    if spec["loop"]:
        points.append(origin)
    path = np.array(points)
    legs = fm.hypot(*np.diff(path, axis=0).T)
    return Motion(origin, path=path, cumulative=np.concatenate([[0.0], np.cumsum(legs)]),
                  speed=float(spec["speed"]), loop=bool(spec["loop"]))
