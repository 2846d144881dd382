"""The obstacle models (flowform.obstacles) and their safety rule: every outline point lies
inside the panel polygon with room for the robot (robot radius + safety margin) to each of its
edges; and what every model gives the renderers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import strict_json

from flowform.fitting import fit_circle
from flowform.geometry import distance_to_edges, inside_polygon, outline_edges, polygons_overlap, signed_area
from flowform.obstacles import MODELS, build_obstacle
from flowform.obstacles.shapes import Arc, Circle, Segment
from flowform.randomness import make_rng


def random_outline(rng, n_points):
    """An irregular star-shaped closed outline with ``n_points`` points."""
    center = rng.uniform(-50.0, 50.0, 2)
    size = rng.uniform(0.5, 15.0)
    angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, n_points))
    radii = size * rng.uniform(0.5, 1.5, n_points)
    return center + np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


def clearance_to_boundary(points, boundary):
    """Distance from each point to the boundary polygon's edges (boundary repeats node 0 last)."""
    return distance_to_edges(points, *outline_edges(boundary[:-1], closed=True))


def check_closed_ring(boundary, n_panels):
    assert boundary.shape == (n_panels + 1, 2)
    np.testing.assert_array_equal(boundary[0], boundary[-1])
    assert signed_area(boundary[:-1]) > 0.0  # counter-clockwise


@pytest.mark.parametrize("seed", range(12))
def test_closed_outline_inside_boundary_with_clearance(seed):
    rng = make_rng(seed, "test-obstacles")
    pts = random_outline(rng, int(rng.integers(5, 16)))
    n_panels = int(rng.choice([6, 10, 17, 40]))
    clearance = float(rng.uniform(0.2, 3.0))
    ob = build_obstacle(pts, closed=True, n_panels=n_panels, clearance=clearance)
    assert isinstance(ob.fit, Circle)
    check_closed_ring(ob.boundary, n_panels)

    # The boundary nodes lie on one circle about the fitted centre ...
    center, _ = fit_circle(pts)
    node_radius = np.linalg.norm(ob.boundary[:-1] - center, axis=1)
    big_r = float(node_radius.mean())
    np.testing.assert_allclose(node_radius, big_r, rtol=1e-12)
    # ... and every outline point is inside the polygon, at least the clearance from every edge.
    assert np.all(inside_polygon(pts, ob.boundary[:-1]))
    assert np.all(clearance_to_boundary(pts, ob.boundary) >= clearance - 1e-9 * big_r)


def test_closed_outline_boundary_radius_is_enclosing_plus_clearance():
    # A square: the least-squares circle is its circumcircle, so R = half-diagonal + clearance.
    pts = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]) * 3.0 + [10.0, -4.0]
    ob = build_obstacle(pts, closed=True, n_panels=12, clearance=1.5)
    np.testing.assert_allclose(ob.fit.center, [10.0, -4.0], atol=1e-12)
    # the 12-gon's edges (not only its vertices) are half-diagonal + clearance from the centre
    np.testing.assert_allclose(np.linalg.norm(ob.boundary - [10.0, -4.0], axis=1) * np.cos(np.pi / 12),
                               3.0 * np.sqrt(2) + 1.5)


def band_tolerance(boundary, half_width):
    """Deviation of the boundary's chords from the smooth band.  The band's tightest convex
    curve is a cap of radius h = ``half_width``; a chord of length L with its ends on such a
    curve stays within the sagitta h - sqrt(h^2 - L^2 / 4) of it.  The nodes themselves sit on a
    finely sampled version of the band (a few 1e-5 h inside it): 1e-3 h covers that."""
    chord = float(np.max(np.linalg.norm(np.diff(boundary, axis=0), axis=1)))
    return half_width - np.sqrt(half_width**2 - 0.25 * chord**2) + 1e-3 * half_width


def _arc_wall(reverse):
    t = np.linspace(0.3, 2.0, 12)
    pts = np.array([5.0, 3.0]) + 20.0 * np.column_stack([np.cos(t), np.sin(t)])
    return pts[::-1] if reverse else pts


def _noisy_arc_wall(reverse):
    rng = make_rng(5, "test-obstacles")
    return _arc_wall(reverse) + rng.normal(0.0, 0.2, (12, 2))


def _straight_wall(reverse):
    x = np.linspace(-3.0, 12.0, 9)
    pts = np.column_stack([x, 2.0 + 0.4 * x])
    return pts[::-1] if reverse else pts


@pytest.mark.parametrize("reverse", [False, True])
@pytest.mark.parametrize(("make", "shape"), [(_arc_wall, Arc), (_noisy_arc_wall, Arc),
                                             (_straight_wall, Segment)])
@pytest.mark.parametrize("n_panels", [10, 96, 200])
def test_open_outline_inside_band_with_clearance(make, shape, reverse, n_panels):
    pts = make(reverse)
    clearance = 1.2
    ob = build_obstacle(pts, closed=False, n_panels=n_panels, clearance=clearance)
    assert isinstance(ob.fit, shape)
    assert not ob.closed
    check_closed_ring(ob.boundary, n_panels)
    assert np.all(inside_polygon(pts, ob.boundary[:-1]))

    # Half-width of the band: the largest distance of a point from the fitted spine + clearance.
    fit = ob.fit
    if isinstance(fit, Segment):
        # collinear: the fit is the wall itself, from its first to its last point
        np.testing.assert_allclose([fit.start, fit.end], pts[[0, -1]], atol=1e-9)
        spine = outline_edges(pts[[0, -1]], closed=False)
    else:
        angles = fit.start_angle + (fit.end_angle - fit.start_angle) * np.linspace(0.0, 1.0, 2000)
        arc = fit.center + fit.radius * np.column_stack([np.cos(angles), np.sin(angles)])
        spine = outline_edges(arc, closed=False)
    half_width = float(np.max(distance_to_edges(pts, *spine))) + clearance
    # Every outline point keeps the clearance to the polygon's edges, whatever N ...
    assert np.all(clearance_to_boundary(pts, ob.boundary) >= clearance - 1e-9)
    # ... and with fine panels the band is no fatter than needed: widened at most by the chords'
    # sagitta (with 10 panels on a long wall the chords are long and the band must widen a lot).
    if n_panels >= 96:
        tol = band_tolerance(ob.boundary, half_width)
        assert tol < 0.1 * clearance
        assert np.all(distance_to_edges(ob.boundary, *spine) <= half_width + 2.0 * tol)


def test_arc_wall_that_would_fold_falls_back_to_enclosing_circle():
    t = np.linspace(0.0, 4.5, 10)
    pts = 3.0 * np.column_stack([np.cos(t), np.sin(t)])  # small radius, large clearance
    ob = build_obstacle(pts, closed=False, n_panels=32, clearance=2.5)
    assert isinstance(ob.fit, Arc)  # still reported as the arc it is
    check_closed_ring(ob.boundary, 32)
    np.testing.assert_allclose(np.linalg.norm(ob.boundary - ob.fit.center, axis=1) * np.cos(np.pi / 32), 3.0 + 2.5,
                               rtol=1e-9)
    assert np.all(clearance_to_boundary(pts, ob.boundary) >= 2.5 - 1e-9)


def _strict_json(value):
    """``value`` through strict JSON: NaN and Infinity are refused both ways."""
    return strict_json(json.dumps(value, allow_nan=False))


_ROCK = random_outline(make_rng(3, "test-obstacles"), 9)


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize(("pts", "closed"), [(_ROCK, True), (_arc_wall(False), False),
                                             (_straight_wall(True), False)], ids=["rock", "arc", "straight"])
def test_every_model_gives_a_ccw_boundary_with_clearance_and_a_drawable_fit(model, pts, closed):
    ob = build_obstacle(pts, closed=closed, n_panels=24, clearance=1.2, model=model)
    assert (ob.model, ob.closed, ob.clearance) == (model, closed, 1.2)
    np.testing.assert_array_equal(ob.outline, pts)
    check_closed_ring(ob.boundary, 24)
    assert np.all(inside_polygon(pts, ob.boundary[:-1]))
    assert np.all(clearance_to_boundary(pts, ob.boundary) >= 1.2 - 1e-9)
    # what renderers use: a polyline near the outline, a label, a report line, a JSON summary
    line = ob.fit_polyline()
    assert line.ndim == 2 and line.shape[0] >= 2 and line.shape[1] == 2
    assert np.all(np.isfinite(line))
    assert np.all(inside_polygon(line, ob.boundary[:-1]))
    assert ob.label.startswith(ob.fit.kind)
    assert ob.describe()
    summary = _strict_json(ob.summary())
    assert summary["model"] == model
    assert summary["kind"] == ob.fit.kind


def test_unknown_model_is_named():
    with pytest.raises(ValueError, match="unknown obstacle model 'blob'; known: circle"):
        build_obstacle(_ROCK, closed=True, n_panels=8, clearance=1.0, model="blob")


def test_shapes_draw_from_their_numbers():
    center = np.array([1.0, -2.0])
    circle = Circle(center, 3.0)
    ring = circle.polyline(64)
    assert ring.shape == (65, 2)
    np.testing.assert_allclose(np.linalg.norm(ring - center, axis=1), 3.0)
    np.testing.assert_allclose(ring[0], ring[-1], atol=1e-12)

    arc = Arc(center, 3.0, 0.5, -1.0)  # clockwise
    line = arc.polyline()
    np.testing.assert_allclose(line[[0, -1]], center + 3.0 * np.array([[np.cos(0.5), np.sin(0.5)],
                                                                        [np.cos(-1.0), np.sin(-1.0)]]))
    np.testing.assert_allclose(np.linalg.norm(line - center, axis=1), 3.0)
    assert _strict_json(arc.summary())["start_angle"] == 0.5

    segment = Segment(np.array([0.0, 0.0]), np.array([3.0, 4.0]))
    np.testing.assert_array_equal(segment.polyline(), [[0.0, 0.0], [3.0, 4.0]])
    assert segment.label == "segment 5.00 m"
    assert _strict_json(segment.summary()) == {"kind": "segment", "start": [0.0, 0.0], "end": [3.0, 4.0]}


def test_polygons_overlap():
    # used by the scenario check that safety boundaries are disjoint
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert not polygons_overlap(square, square + np.array([1.5, 0.0]))
    assert polygons_overlap(square, square + np.array([0.5, 0.5]))  # corners inside each other
    assert polygons_overlap(square, 0.25 + 0.5 * square)  # containment, no crossing edges
    assert polygons_overlap(0.25 + 0.5 * square, square)
    angles = np.pi / 2 + np.array([0.0, 2.0, 4.0]) * np.pi / 3
    triangle = np.column_stack([np.cos(angles), np.sin(angles)])
    assert polygons_overlap(triangle, -triangle)  # star of David: edges cross, no vertex inside
    assert not polygons_overlap(triangle, triangle + np.array([3.0, 0.0]))
