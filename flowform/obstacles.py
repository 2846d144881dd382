"""From an obstacle outline to the panel boundary the flow goes around.

Safety rule (the paper fits circles but does not say how far the robot must stay away):
a least-squares circle cuts through its outline, so points stick out.  The panel boundary is
inflated until it encloses every outline point with room for the robot:

* closed outline -> least-squares circle (centre c, radius r_fit), boundary radius
  ``R = max_i |p_i - c| + robot_radius + safety_margin``;
* open outline (a wall) -> least-squares arc (or a straight segment when the points are
  collinear), boundary = the band of half-width
  ``h = max_i dist(p_i, arc) + robot_radius + safety_margin`` around it (two offset arcs joined
  by semicircular caps).  When the band would fold over the arc's centre (``h`` close to the
  radius) it falls back to the enclosing circle above.

Every boundary is a closed, counter-clockwise polygon cut into N panels of equal length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowform.fitting import FitError, fit_arc, fit_circle
from flowform.geometry import distance_to_edges, outline_edges, signed_area
from flowform.panel import circle_nodes

#: Samples per curved piece when building a band boundary before resampling into panels.
_DENSE = 256


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: its true outline, the fitted shape, and the inflated panel boundary.

    ``kind`` is ``"circle"``, ``"arc"`` or ``"segment"``.  ``center``/``radius`` describe the
    least-squares circle (``radius`` is ``inf`` for a segment); ``start_angle``/``end_angle``
    the arc; ``boundary`` is the (N+1, 2) closed node array handed to the panel method.
    """

    outline: np.ndarray
    closed: bool
    kind: str
    center: np.ndarray
    radius: float
    start_angle: float
    end_angle: float
    clearance: float
    boundary: np.ndarray


def build_obstacle(points: np.ndarray, closed: bool, n_panels: int, clearance: float) -> Obstacle:
    """Fit an outline and inflate it by ``clearance`` (robot radius + safety margin).

    Raises:
        FitError: a closed outline whose points do not define a circle.
    """
    pts = np.asarray(points, dtype=float)
    if closed:
        center, radius = fit_circle(pts)
        return _circle_obstacle(pts, center, radius, n_panels, clearance, kind="circle")
    try:
        center, radius, start, end = fit_arc(pts)
    except FitError:
        return _segment_obstacle(pts, n_panels, clearance)
    sweep = end - start
    angles = start + sweep * np.linspace(0.0, 1.0, _DENSE)
    spine = center + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    half_width = float(np.max(distance_to_edges(pts, *outline_edges(spine, closed=False)))) + clearance
    if radius - half_width < 0.25 * half_width or abs(sweep) > 2.0 * np.pi - 1e-9:
        return _circle_obstacle(pts, center, radius, n_panels, clearance, kind="arc",
                                start=start, end=end)
    outer = center + (radius + half_width) * np.column_stack([np.cos(angles), np.sin(angles)])
    inner = center + (radius - half_width) * np.column_stack([np.cos(angles), np.sin(angles)])[::-1]
    direction = np.sign(sweep)
    end_cap = _cap(spine[-1], angles[-1], direction, half_width)
    start_cap = _cap(spine[0], angles[0] + np.pi, direction, half_width)
    ring = np.concatenate([outer, end_cap, inner, start_cap])
    return Obstacle(pts, False, "arc", center, radius, start, end, clearance,
                    _resample_closed(ring, n_panels))


def _circle_obstacle(pts: np.ndarray, center: np.ndarray, radius: float, n_panels: int,
                     clearance: float, kind: str, start: float = 0.0,
                     end: float = 2.0 * np.pi) -> Obstacle:
    enclosing = float(np.max(np.linalg.norm(pts - center, axis=1)))
    boundary = circle_nodes(center, enclosing + clearance, n_panels)
    return Obstacle(pts, kind == "circle", kind, center, radius, start, end, clearance, boundary)


def _cap(point: np.ndarray, radial_angle: float, direction: float, half_width: float) -> np.ndarray:
    """Semicircle of radius ``half_width`` about ``point`` from the outer to the inner side."""
    turn = np.linspace(0.0, np.pi, _DENSE)[1:-1]
    angle = radial_angle + direction * turn
    return point + half_width * np.column_stack([np.cos(angle), np.sin(angle)])


def _segment_obstacle(pts: np.ndarray, n_panels: int, clearance: float) -> Obstacle:
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean)
    axis = vt[0]
    t = (pts - mean) @ axis
    a, b = mean + t.min() * axis, mean + t.max() * axis
    half_width = float(np.max(distance_to_edges(pts, a[None], b[None]))) + clearance
    normal = np.array([axis[1], -axis[0]])
    heading = float(np.arctan2(axis[1], axis[0]))
    ring = np.concatenate([
        [a + half_width * normal, b + half_width * normal],
        _cap(b, heading - 0.5 * np.pi, 1.0, half_width),
        [b - half_width * normal, a - half_width * normal],
        _cap(a, heading + 0.5 * np.pi, 1.0, half_width),
    ])
    return Obstacle(pts, False, "segment", 0.5 * (a + b), float("inf"), heading, heading,
                    clearance, _resample_closed(ring, n_panels))


def _resample_closed(ring: np.ndarray, n_panels: int) -> np.ndarray:
    """N+1 nodes at equal arc length along a closed ring, counter-clockwise, first = last."""
    if signed_area(ring) < 0.0:
        ring = ring[::-1]
    closed = np.vstack([ring, ring[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    stations = np.linspace(0.0, s[-1], n_panels + 1)
    nodes = np.column_stack([np.interp(stations, s, closed[:, 0]), np.interp(stations, s, closed[:, 1])])
    nodes[-1] = nodes[0]
    return nodes
