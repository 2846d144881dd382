"""The ``outline`` obstacle model: panels along the obstacle's own outline, offset outward.

The safety boundary is the outward offset (the Minkowski sum with a disc of radius d) of the
true outline O,

    B(d) = { x : dist(x, O) <= d },    d >= clearance = robot_radius + safety_margin,

computed as shapely's ``buffer`` with round joins does it (:func:`round_offset`): the union of
the outline's region, a rectangle along each edge and round fans at the nodes, for a closed
outline, an open wall and every part of a merged body.  The fans' corners come from
flowform.fpmath: GEOS's buffer computes them with the C library's cos and sin, whose last bits
differ between CPUs, and these points end up in the recording.  Holes of the union are
filled: a pocket enclosed by one body cannot be reached by the flow from outside.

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

from flowform import conventions
from flowform import fpmath as fm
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
        union = shapely.unary_union([round_offset(g, offset) for g in geoms])
        if isinstance(union, Polygon):
            break
        pieces = list(union.geoms)
        gap = max(min(a.distance(b) for b in pieces if b is not a) for a in pieces)
        offset += 0.5 * gap + 1e-9 * max(1.0, offset)
    ring = np.asarray(union.exterior.coords)[:-1]
    return (ring if signed_area(ring) > 0.0 else ring[::-1]), offset


def round_offset(geom: Polygon | LineString | LinearRing, offset: float) -> Polygon:
    """B(offset) of a polygon, a polyline or a ring, as shapely's ``buffer(offset, quad_segs)``
    makes it with round joins and caps: the union of the region (a polygon's), a rectangle of
    half-width ``offset`` along each edge, at each node on either side a fan from one edge's
    offset corner to the next one's, and at each end of an open polyline a half disc.  A fan
    turns by at most pi / (2 QUAD_SEGMENTS) a step, its corners on the circle, from
    flowform.fpmath (GEOS computes them with the C library's cos and sin)."""
    ring = not isinstance(geom, LineString) or isinstance(geom, LinearRing)
    nodes = np.asarray(geom.exterior.coords if isinstance(geom, Polygon) else geom.coords, dtype=float)
    steps = np.diff(nodes, axis=0)
    keep = np.concatenate([[True], (steps[:, 0] != 0.0) | (steps[:, 1] != 0.0)])
    nodes = nodes[keep]  # no zero-length edge
    a, b = nodes[:-1], nodes[1:]
    d = b - a
    length = fm.hypot(d[:, 0], d[:, 1])
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / length[:, None]  # left of each edge
    pieces = list(shapely.polygons(np.stack([a + offset * normal, b + offset * normal, b - offset * normal,
                                             a - offset * normal], axis=1)))
    if isinstance(geom, Polygon):
        pieces.append(geom)
    if ring:  # node k joins edge k - 1 to edge k, cyclically
        joins = [(a[k], normal[k - 1], normal[k]) for k in range(len(a))]
        joins = [(p, s * n_in, s * n_out) for p, n_in, n_out in joins for s in (1.0, -1.0)]
    else:
        joins = [(a[k], s * normal[k - 1], s * normal[k]) for k in range(1, len(a)) for s in (1.0, -1.0)]
    fans = [_fan(p, n_in, n_out, offset) for p, n_in, n_out in joins]
    if not ring:  # round caps: half discs through the outward direction
        fans += [_fan(a[0], normal[0], -normal[0], offset, turn=np.pi),
                 _fan(b[-1], -normal[-1], normal[-1], offset, turn=np.pi)]
    pieces += [f for f in fans if f is not None]
    return shapely.unary_union(pieces)


def _fan(center: np.ndarray, n_from: np.ndarray, n_to: np.ndarray, radius: float,
         turn: float | None = None) -> Polygon | None:
    """The sector about ``center`` from unit direction ``n_from`` to ``n_to`` (the shorter way,
    or counter-clockwise by ``turn``), as a polygon with its corners on the circle; None when
    the two directions coincide."""
    start = fm.arctan2(float(n_from[1]), float(n_from[0]))
    if turn is None:
        turn = float(conventions.wrap(fm.arctan2(float(n_to[1]), float(n_to[0])) - start))
    if abs(turn) < 1e-12:
        return None
    count = max(1, int(np.ceil(abs(turn) / (0.5 * np.pi / QUAD_SEGMENTS))))
    angles = start + (turn / count) * np.arange(1, count)
    arc = center + radius * np.column_stack([fm.cos(angles), fm.sin(angles)])
    # the ends exactly at the edges' offset corners, so that fan and rectangles meet without a sliver
    return Polygon([center, center + radius * n_from, *arc, center + radius * n_to])
