"""Least-squares circle and arc fits (flowform.fitting): known circles, optimality, arcs, errors."""

from __future__ import annotations

import numpy as np
import pytest

from flowform.conventions import wrap
from flowform.fitting import FitError, fit_arc, fit_circle
from flowform.randomness import make_rng


def circle_points(center, radius, angles):
    return np.asarray(center, dtype=float) + radius * np.column_stack([np.cos(angles), np.sin(angles)])


def geometric_cost(points, center, radius):
    """Eq. 12-14: sum of squared geometric distances to the circle."""
    return float(np.sum((np.hypot(points[:, 0] - center[0], points[:, 1] - center[1]) - radius) ** 2))


CIRCLES = [
    ((0.0, 0.0), 1.0),
    ((3.5, -2.0), 12.0),
    ((1.0e4, -3.0e4), 5.0),
    ((3.0, 4.0), 1.0e-3),
    ((-250.0, 80.0), 400.0),
]


@pytest.mark.parametrize(("center", "radius"), CIRCLES)
@pytest.mark.parametrize("span", [2.0 * np.pi, 1.0])  # a full outline and a 57 degree arc of it
def test_fit_circle_recovers_exact_circle(center, radius, span):
    angles = 0.3 + np.linspace(0.0, span, 13, endpoint=span < 2.0 * np.pi)
    c, r = fit_circle(circle_points(center, radius, angles))
    assert c.shape == (2,)
    assert np.linalg.norm(c - center) <= 1e-9 * radius
    assert abs(r - radius) <= 1e-9 * radius


@pytest.mark.parametrize("seed", range(6))
def test_fit_circle_with_noise_is_within_noise(seed):
    rng = make_rng(seed, "test-fitting")
    center = rng.uniform(-100.0, 100.0, 2)
    radius = rng.uniform(0.5, 20.0)
    n, sigma = 50, 0.01 * radius
    pts = circle_points(center, radius, rng.uniform(0.0, 2.0 * np.pi, n)) + rng.normal(0.0, sigma, (n, 2))
    c, r = fit_circle(pts)
    # Standard errors are ~ sigma * sqrt(2 / n) = 0.002 r; 0.01 r is a 5-sigma bound.
    assert np.linalg.norm(c - center) <= 0.01 * radius
    assert abs(r - radius) <= 0.01 * radius


@pytest.mark.parametrize("seed", range(4))
def test_fit_circle_minimises_geometric_cost(seed):
    rng = make_rng(seed, "test-fitting")
    center = rng.uniform(-10.0, 10.0, 2)
    radius = rng.uniform(1.0, 5.0)
    # A noisy partial arc: the algebraic (Kasa) fit is biased there, so the geometric
    # refinement matters.
    angles = rng.uniform(0.0, 2.0, 40)
    pts = circle_points(center, radius, angles) + rng.normal(0.0, 0.05 * radius, (40, 2))
    c, r = fit_circle(pts)
    best = geometric_cost(pts, c, r)
    params = np.array([c[0], c[1], r])
    for scale in (1e-2, 1e-4, 1e-6):
        for _ in range(100):
            step = rng.standard_normal(3)
            trial = params + scale * radius * step / np.linalg.norm(step)
            assert geometric_cost(pts, trial[:2], trial[2]) >= best * (1.0 - 1e-12)

    # ... and does at least as well as the algebraic fit computed here independently.
    design = np.column_stack([2.0 * pts, np.ones(len(pts))])
    (a, b, k), *_ = np.linalg.lstsq(design, np.sum(pts * pts, axis=1), rcond=None)
    kasa_cost = geometric_cost(pts, (a, b), np.sqrt(k + a * a + b * b))
    assert best <= kasa_cost


ARCS = [
    # centre, radius, first polar angle, last polar angle (points follow start -> end)
    ((1.0, 2.0), 3.0, 0.3, 1.5),  # counter-clockwise
    ((1.0, 2.0), 3.0, 1.5, 0.3),  # clockwise
    ((-5.0, 7.0), 2.0, -2.5, 2.9),  # counter-clockwise, sweep 5.4 > pi
    ((0.0, 0.0), 1.0, 2.9, -3.0),  # clockwise, across the -pi/pi cut, sweep 5.9 > pi
    ((10.0, 10.0), 4.0, 3.0, 8.5),  # counter-clockwise, across the cut, sweep 5.5
    ((1.0e4, -3.0e4), 5.0, -1.0, -5.0),  # clockwise, far from the origin
]


@pytest.mark.parametrize(("center", "radius", "first", "last"), ARCS)
def test_fit_arc_recovers_known_arc(center, radius, first, last):
    pts = circle_points(center, radius, np.linspace(first, last, 15))
    c, r, start, end = fit_arc(pts)
    assert np.linalg.norm(c - center) <= 1e-9 * radius
    assert abs(r - radius) <= 1e-9 * radius
    # start is the polar angle of the first point (as an angle: compare modulo 2 pi).
    assert abs(wrap(start - first)) <= 1e-9
    true_sweep = last - first
    if true_sweep > 0:
        assert end > start
    else:
        assert end < start
    assert end - start == pytest.approx(true_sweep, abs=1e-9)


def test_fit_arc_start_is_polar_angle_of_first_point():
    pts = circle_points((2.0, -1.0), 3.0, np.linspace(-0.7, 0.9, 6))
    c, _, start, _ = fit_arc(pts)
    assert start == pytest.approx(np.arctan2(pts[0, 1] - c[1], pts[0, 0] - c[0]), abs=1e-12)


def _line_with_noise(noise):
    rng = make_rng(99, "test-fitting")
    x = np.linspace(0.0, 10.0, 12)
    return np.column_stack([x, 3.0 + 0.5 * x + noise * rng.standard_normal(len(x))])


BAD_INPUTS = {
    "two points": (np.array([[0.0, 0.0], [1.0, 1.0]]), "at least 3 points"),
    "no points": (np.zeros((0, 2)), "at least 3 points"),
    "coincident": (np.full((6, 2), 4.2), "coincide"),
    "collinear": (np.column_stack([np.arange(5.0), 2.0 * np.arange(5.0) - 1.0]), "collinear"),
    "nearly collinear 1e-9": (_line_with_noise(1e-9), "collinear"),
    "nearly collinear 1e-6": (_line_with_noise(1e-6), "collinear"),
    "nan": (np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 1.0], [0.0, 3.0]]), "nan"),
    "inf": (np.array([[0.0, 0.0], [1.0, np.inf], [2.0, 1.0]]), "infinity"),
    "three columns": (np.zeros((4, 3)), "shape"),
    "flat": (np.zeros(6), "shape"),
}


@pytest.mark.parametrize("fit", [fit_circle, fit_arc])
@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_degenerate_inputs_raise_fit_error(fit, case):
    points, phrase = BAD_INPUTS[case]
    with pytest.raises(FitError) as info:
        fit(points)
    message = str(info.value)
    assert phrase.lower() in message.lower()
    assert "\n" not in message


def test_fit_error_is_a_value_error():
    assert issubclass(FitError, ValueError)
