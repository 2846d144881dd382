"""The ``outline`` obstacle model: panels along the obstacle's own outline, offset outward.

The safety boundary is the outward offset (the Minkowski sum with a disc of radius d) of the
true outline O,

    B(d) = { x : dist(x, O) <= d },    d >= clearance = robot_radius + safety_margin,

computed with shapely: ``Polygon(points).buffer(d)`` for a closed outline,
``LineString(points).buffer(d)`` for an open wall, and the ``unary_union`` of the parts'
offsets for a merged body.  Holes of the union are filled: a pocket enclosed by one body cannot
be reached by the flow from outside.

The exterior ring of B(d) is cut into N panels at equal **arc length** (not by curvature: the
offset's curvature is bounded by 1/d everywhere, so equal lengths already resolve it),
counter-clockwise, closed.  The chords cut each round corner of B(d) by up to s^2 / (8 d)
(s the panel length), so d starts at the clearance and grows by the measured deficit until
every outline edge (exact segment distances from shapely) lies at least the clearance inside
the N-panel polygon.  For a circle of radius a that ends at d = (a + c) / cos(pi / N) - a: the
panel polygon converges to the cylinder of radius a + c as N grows.

The fit that is drawn and reported is B(clearance) itself, the region the robot's centre must
stay out of; the panel polygon encloses it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import LinearRing, LineString, Polygon

from flowform.fitting import FitError
from flowform.geometry import resample_closed, signed_area
from flowform.obstacles.base import Obstacle, Outline
from flowform.obstacles.shapes import OffsetPolygon

#: This model's name in :data:`flowform.obstacles.MODELS`.
MODEL = "outline"

#: Straight pieces per quarter turn of a round offset corner (shapely's ``quad_segs``).
QUAD_SEGMENTS = 16
#: Widening steps before giving up (each removes the measured deficit; a few suffice).
_MAX_STEPS = 100


def build(parts: Sequence[Outline], n_panels: int, clearance: float) -> Obstacle:
    """Offset the outline(s) by at least ``clearance`` and cut the offset into ``n_panels`` panels.

    Raises:
        FitError: the outline has no extent, or N panels cannot keep the clearance.
    """
    parts = tuple(Outline(np.asarray(p.points, dtype=float), p.closed) for p in parts)
    geoms = [_geometry(p) for p in parts]
    if all(g.length == 0.0 for g in geoms):
        raise FitError("the outline's points coincide")
    # Distances are measured to the outline's edges, so a closed one counts as its ring.
    edges = [g.exterior if isinstance(g, Polygon) else g for g in geoms]
    # The fit: the offset by the clearance, or by the least offset that joins a merged body.
    fit_ring, offset = _offset_ring(geoms, clearance)
    for _ in range(_MAX_STEPS):
        ring, offset = _offset_ring(geoms, offset)
        nodes = resample_closed(ring, n_panels)
        polygon = Polygon(nodes[:-1])
        if polygon.is_valid and all(polygon.contains(e) for e in edges):
            depth = min(LinearRing(nodes[:-1]).distance(e) for e in edges)
        else:  # a chord left part of the outline outside: widen by a panel length
            depth = clearance - float(np.max(np.linalg.norm(np.diff(nodes, axis=0), axis=1)))
        deficit = clearance - depth
        if deficit <= 0.0:  # strictly, so that the fit B(clearance) lies inside the panels
            fit = OffsetPolygon(fit_ring, clearance if len(parts) == 1 else offset, panel_offset=offset)
            return Obstacle(parts=parts, clearance=clearance, boundary=nodes, fit=fit, model=MODEL)
        offset += deficit + 1e-6 * offset
    raise FitError(f"{n_panels} panels cannot keep every outline point {clearance:g} m inside; use more panels")


def _geometry(part: Outline) -> Polygon | LineString:
    if not part.closed:
        return LineString(part.points)
    polygon = Polygon(part.points)
    if polygon.is_valid and polygon.area > 0.0:
        return polygon
    # a self-crossing outline: the region it encloses; a flat one: its ring, as a wall
    valid = shapely.make_valid(polygon)
    return valid if isinstance(valid, Polygon) and valid.area > 0.0 else LinearRing(part.points)


def _offset_ring(geoms: list, offset: float) -> tuple[np.ndarray, float]:
    """(K, 2) exterior of the union of the parts offset by ``offset``, counter-clockwise, and
    the offset used.

    Parts of a merged body whose offsets do not touch at ``offset`` (their boundaries
    overlapped only after each was widened) are offset further until they form one region:
    by half the widest gap at a time.
    """
    while True:
        union = shapely.unary_union([g.buffer(offset, quad_segs=QUAD_SEGMENTS) for g in geoms])
        if isinstance(union, Polygon):
            break
        pieces = list(union.geoms)
        gap = max(min(a.distance(b) for b in pieces if b is not a) for a in pieces)
        offset += 0.5 * gap + 1e-9 * max(1.0, offset)
    ring = np.asarray(union.exterior.coords)[:-1]
    return (ring if signed_area(ring) > 0.0 else ring[::-1]), offset
