"""The paper's obstacle model (registry name ``circle``): a least-squares circle or arc, inflated.

Safety rule (the paper fits circles but does not say how far the robot must stay away):
a least-squares circle cuts through its outline, so points stick out.  The panel boundary is
inflated until it encloses every outline point with room for the robot:

* closed outline -> least-squares circle (centre c, radius r_fit); the boundary is the
  regular N-gon whose *edges* are ``R = max_i |p_i - c| + robot_radius + safety_margin`` from
  c (its vertices at R / cos(pi/N));
* open outline (a wall) -> least-squares arc (or a straight segment when the points are
  collinear); the boundary is a band around it (two offset arcs joined by semicircular caps)
  of half-width at least ``max_i dist(p_i, arc) + robot_radius + safety_margin``, widened until
  every outline point is that clearance inside the N-panel polygon (the chords cut the caps).
  When the band would fold over the arc's centre it falls back to the enclosing N-gon above.

So every outline point is at least ``robot_radius + safety_margin`` inside the panel polygon.
Every boundary is a closed, counter-clockwise polygon cut into N panels of equal length.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from flowform import fpmath, linalg
from flowform.fitting import FitError, fit_arc, fit_circle
from flowform.geometry import distance_to_edges, outline_edges, resample_closed, signed_distance
from flowform.obstacles.base import Obstacle, Outline, Shape
from flowform.obstacles.shapes import Arc, Circle, Segment
from flowform.panel import circle_nodes

#: This model's name in :data:`flowform.obstacles.MODELS`.
MODEL = "circle"

#: Samples per curved piece when building a band boundary before resampling into panels.
_DENSE = 256


def build(parts: Sequence[Outline], n_panels: int, clearance: float) -> Obstacle:
    """Fit an outline and inflate it by ``clearance`` (robot radius + safety margin).

    Several parts (a merged body) get one least-squares circle through all their points and
    the enclosing N-gon around all of them: the disc holds every point, so it holds their
    convex hull, and with it every edge of every part, open or closed.

    Raises:
        FitError: a closed outline (or merged points) that does not define a circle.
    """
    parts = tuple(Outline(np.asarray(p.points, dtype=float), p.closed) for p in parts)
    if len(parts) > 1 or parts[0].closed:
        pts = np.vstack([p.points for p in parts])
        center, radius = fit_circle(pts)
        return _obstacle(parts, clearance, _enclosing_ngon(pts, center, n_panels, clearance), Circle(center, radius))
    pts = parts[0].points
    try:
        center, radius, start, end = fit_arc(pts)
    except FitError:
        return _segment_obstacle(parts, n_panels, clearance)
    sweep = end - start
    angles = start + sweep * np.linspace(0.0, 1.0, _DENSE)
    unit = np.column_stack([fpmath.cos(angles), fpmath.sin(angles)])
    spine = center + radius * unit
    direction = np.sign(sweep)

    def ring(half_width: float) -> np.ndarray:
        return np.concatenate([
            center + (radius + half_width) * unit,
            _cap(spine[-1], angles[-1], direction, half_width),
            center + (radius - half_width) * unit[::-1],
            _cap(spine[0], angles[0] + np.pi, direction, half_width),
        ])

    half_width = float(np.max(distance_to_edges(pts, *outline_edges(spine, closed=False)))) + clearance
    boundary = None
    if abs(sweep) < 2.0 * np.pi - 1e-9:
        boundary = _widen_until_clear(pts, ring, half_width, clearance, n_panels,
                                      max_half_width=radius / 1.25)
    if boundary is None:  # the band would fold over the arc's centre: enclose it in a circle
        boundary = _enclosing_ngon(pts, center, n_panels, clearance)
    return _obstacle(parts, clearance, boundary, Arc(center, radius, start, end))


def _obstacle(parts: tuple[Outline, ...], clearance: float, boundary: np.ndarray, fit: Shape) -> Obstacle:
    return Obstacle(parts=parts, clearance=clearance, boundary=boundary, fit=fit, model=MODEL)


def _widen_until_clear(pts: np.ndarray, ring: Callable[[float], np.ndarray], half_width: float,
                       clearance: float, n_panels: int, max_half_width: float = np.inf) -> np.ndarray | None:
    """Panel nodes of ``ring(h)``, with h grown until every outline point lies ``clearance``
    inside the panel polygon (its chords cut the curved band); None past ``max_half_width``."""
    for _ in range(50):
        if half_width > max_half_width:
            return None
        nodes = resample_closed(ring(half_width), n_panels)
        depth = -signed_distance(pts, nodes[:-1], closed=True)  # > 0 inside
        deficit = clearance - float(np.min(depth))
        if deficit <= 1e-9 * max(1.0, clearance):
            return nodes
        half_width += deficit + 1e-6 * half_width
    return None


def _enclosing_ngon(pts: np.ndarray, center: np.ndarray, n_panels: int, clearance: float) -> np.ndarray:
    enclosing = float(np.max(np.linalg.norm(pts - center, axis=1)))
    # The N-gon's edges are cos(pi/N) times its vertex radius from the centre: size the
    # vertices so the edges, not only the corners, keep the clearance.
    return circle_nodes(center, (enclosing + clearance) / fpmath.cos(np.pi / n_panels), n_panels)


def _cap(point: np.ndarray, radial_angle: float, direction: float, half_width: float) -> np.ndarray:
    """Semicircle of radius ``half_width`` about ``point`` from the outer to the inner side."""
    turn = np.linspace(0.0, np.pi, _DENSE)[1:-1]
    angle = radial_angle + direction * turn
    return point + half_width * np.column_stack([fpmath.cos(angle), fpmath.sin(angle)])


def _segment_obstacle(parts: tuple[Outline, ...], n_panels: int, clearance: float) -> Obstacle:
    pts = parts[0].points
    mean = pts.mean(axis=0)
    axis = linalg.principal_axis(pts)  # from the first point towards the last
    offsets = pts - mean
    t = offsets[:, 0] * axis[0] + offsets[:, 1] * axis[1]
    a, b = mean + t.min() * axis, mean + t.max() * axis
    half_width = float(np.max(distance_to_edges(pts, a[None], b[None]))) + clearance
    normal = np.array([axis[1], -axis[0]])
    heading = fpmath.arctan2(float(axis[1]), float(axis[0]))

    def ring(h: float) -> np.ndarray:
        return np.concatenate([
            [a + h * normal, b + h * normal],
            _cap(b, heading - 0.5 * np.pi, 1.0, h),
            [b - h * normal, a - h * normal],
            _cap(a, heading + 0.5 * np.pi, 1.0, h),
        ])

    boundary = _widen_until_clear(pts, ring, half_width, clearance, n_panels)
    # the band is built from a to b (the axis' sign); the fit runs in outline order
    fit = Segment(a, b) if t[0] <= t[-1] else Segment(b, a)
    return _obstacle(parts, clearance, boundary, fit)
