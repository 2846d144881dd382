"""Distances between points and obstacle outlines (polygons or polylines)."""

from __future__ import annotations

import numpy as np


def outline_edges(outline: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Edge start and end points of an outline; a closed one gains its closing edge."""
    pts = np.asarray(outline, dtype=float)
    ends = np.roll(pts, -1, axis=0) if closed else pts[1:]
    starts = pts if closed else pts[:-1]
    return starts, ends


def distance_to_edges(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(M,) distance from each point to the nearest of the segments starts[k]-ends[k]."""
    p = np.atleast_2d(np.asarray(points, dtype=float))[:, None, :]
    d = ends - starts
    len2 = np.maximum(np.sum(d * d, axis=1), 1e-300)
    t = np.clip(np.sum((p - starts) * d, axis=2) / len2, 0.0, 1.0)
    nearest = starts + t[..., None] * d
    return np.min(np.linalg.norm(p - nearest, axis=2), axis=1)


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(M,) True where a point lies strictly inside the closed polygon (crossing rule)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    x, y = p[:, :1], p[:, 1:]
    straddles = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.sum(straddles & (x < x_cross), axis=1) % 2 == 1


def signed_distance(points: np.ndarray, outline: np.ndarray, closed: bool) -> np.ndarray:
    """(M,) distance from points to an outline, negative inside a closed outline."""
    dist = distance_to_edges(points, *outline_edges(outline, closed))
    if closed:
        dist = np.where(inside_polygon(points, outline), -dist, dist)
    return dist


def signed_area(polygon: np.ndarray) -> float:
    """Shoelace area: positive for a counter-clockwise polygon."""
    x, y = np.asarray(polygon, dtype=float).T
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two closed polygons (vertices, first not repeated) cross or one contains the other."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if inside_polygon(a[:1], b)[0] or inside_polygon(b[:1], a)[0]:
        return True
    p, q = a[:, None, :], np.roll(a, -1, axis=0)[:, None, :]
    r, s = b[None, :, :], np.roll(b, -1, axis=0)[None, :, :]

    def orient(o: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Cross product (u - o) x (w - o): its sign tells which side of o-u the point w is."""
        du, dw = u - o, w - o
        return du[..., 0] * dw[..., 1] - du[..., 1] * dw[..., 0]

    crosses = (orient(p, q, r) * orient(p, q, s) < 0.0) & (orient(r, s, p) * orient(r, s, q) < 0.0)
    return bool(np.any(crosses))


def resample_closed(ring: np.ndarray, n_panels: int) -> np.ndarray:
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
