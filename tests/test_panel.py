"""Lumped-vortex panel method (flowform.panel) against analytic results and its own conventions."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from flowform.navigation import build_field
from flowform.panel import PanelField, circle_nodes
from flowform.randomness import make_rng
from flowform.scenario import load_scenario

PAPER = "scenarios/paper.yaml"


def plate_nodes(chord, n_panels):
    """Open flat plate from the leading edge (0, 0) to the trailing edge (chord, 0)."""
    return np.column_stack([np.linspace(0.0, chord, n_panels + 1), np.zeros(n_panels + 1)])


def reference_velocity(field, points):
    """Eq. 11 summed element by element from the formulas in conventions.py (real arithmetic)."""
    points = np.asarray(points, dtype=float)
    out = np.tile(np.asarray(field.free_stream, dtype=float), (len(points), 1))

    def add(pos, vel_of_d):
        d = points - np.asarray(pos, dtype=float)
        r2 = np.sum(d * d, axis=1)
        safe = np.where(r2 == 0.0, 1.0, r2)
        contrib = vel_of_d(d) / safe[:, None]
        contrib[r2 == 0.0] = 0.0  # a singular term contributes nothing (panel.py docstring)
        out[:] += contrib

    for q, gamma in zip(field.vortex_points, field.strengths, strict=True):
        add(q, lambda d, g=gamma: g / (2.0 * np.pi) * np.column_stack([d[:, 1], -d[:, 0]]))
    for s, sigma in field.sources:
        add(s, lambda d, k=sigma: k / (2.0 * np.pi) * d)
    for g, mu in field.sinks:
        add(g, lambda d, k=mu: -k / (2.0 * np.pi) * d)
    return out


# -- flat plate: the lumped-vortex theorem ------------------------------------------------------

@pytest.mark.parametrize("n_panels", [1, 2, 5, 17, 64])
@pytest.mark.parametrize("alpha", [0.1, -0.25, 0.5, -1.0])
def test_flat_plate_total_circulation(n_panels, alpha):
    chord, speed = 2.5, 1.7
    field = PanelField([plate_nodes(chord, n_panels)],
                       free_stream=(speed * np.cos(alpha), speed * np.sin(alpha)))
    expected = np.pi * chord * speed * np.sin(alpha)
    assert field.strengths.sum() == pytest.approx(expected, rel=1e-10)
    assert field.circulations()[0] == pytest.approx(expected, rel=1e-10)


def test_flat_plate_geometry_of_elements():
    chord, n = 4.0, 4
    field = PanelField([plate_nodes(chord, n)], free_stream=(1.0, 0.1))
    left = np.arange(n) * chord / n
    np.testing.assert_allclose(field.vortex_points[:, 0], left + 0.25 * chord / n)
    np.testing.assert_allclose(field.collocation_points[:, 0], left + 0.75 * chord / n)
    # normal = tangent (1, 0) turned by -90 degrees
    np.testing.assert_allclose(field.normals, np.tile([0.0, -1.0], (n, 1)))


# -- circle: no penetration and convergence to the analytic cylinder flow ----------------------

CENTER = np.array([1.0, -0.5])
R = 2.0
U = 1.3


def _ring_points():
    r = np.linspace(1.5, 3.0, 7) * R
    theta = np.linspace(0.0, 2.0 * np.pi, 90, endpoint=False)
    rr, tt = np.meshgrid(r, theta)
    return (rr * np.exp(1j * tt)).ravel()


def _cylinder_error(n_panels):
    field = PanelField([circle_nodes(CENTER, R, n_panels)], free_stream=(U, 0.0))
    z = _ring_points()
    w = U * (1.0 - R**2 / z**2)  # u - i v of the non-lifting cylinder
    vel = field.velocity(np.column_stack([z.real + CENTER[0], z.imag + CENTER[1]]))
    return field, float(np.max(np.hypot(vel[:, 0] - w.real, vel[:, 1] + w.imag)))


@pytest.mark.parametrize("n_panels", [8, 20, 33, 160])
def test_circle_no_flow_through_collocation_points(n_panels):
    field = PanelField([circle_nodes(CENTER, R, n_panels)], free_stream=(U * np.cos(0.4), U * np.sin(0.4)))
    normal_velocity = np.einsum("ij,ij->i", field.velocity(field.collocation_points), field.normals)
    assert np.max(np.abs(normal_velocity)) <= 1e-12 * U


def test_circle_normals_point_outward():
    field = PanelField([circle_nodes(CENTER, R, 24)], free_stream=(U, 0.0))
    radial = field.collocation_points - CENTER
    assert np.all(np.einsum("ij,ij->i", radial, field.normals) > 0.0)


def test_circle_converges_to_cylinder_flow_first_order():
    errors = []
    for n in (20, 40, 80, 160):
        field, err = _cylinder_error(n)
        errors.append(err)
        assert abs(field.circulations()[0]) <= 1e-10 * U * R
    ratios = [a / b for a, b in itertools.pairwise(errors)]
    for ratio in ratios:
        assert 1.6 <= ratio <= 2.6, (errors, ratios)
    # first order: the error times N stays put
    assert errors[-1] * 160 == pytest.approx(errors[0] * 20, rel=0.3)


# -- far-field expansion against the direct sum ------------------------------------------------

def _far_fraction(field, points):
    """Fraction of points beyond 2x each boundary's vortex radius (where the expansion is used)."""
    fractions = []
    for s in field.panel_slices:
        zc = field.vortex_points[s].mean(axis=0)
        radius = np.max(np.linalg.norm(field.vortex_points[s] - zc, axis=1))
        fractions.append(np.mean(np.linalg.norm(points - zc, axis=1) > 2.0 * radius))
    return fractions


def _assert_matches_reference(field, points):
    got = field.velocity(points)
    ref = reference_velocity(field, points)
    assert got.shape == points.shape
    err = np.linalg.norm(got - ref, axis=1)
    scale = np.linalg.norm(ref, axis=1) + np.linalg.norm(field.free_stream)
    assert np.max(err / scale) <= 1e-12


def test_far_field_expansion_matches_direct_sum_paper_field():
    field = build_field(load_scenario(PAPER))
    rng = make_rng(1, "test-panel")
    points = rng.uniform([-70.0, -40.0], [110.0, 110.0], (20000, 2))
    assert all(f > 0.5 for f in _far_fraction(field, points))  # the expansion is exercised
    _assert_matches_reference(field, points)


def test_far_field_expansion_matches_direct_sum_near_threshold():
    # Many panels on two circles, points on rings just inside and just outside 2x the radius.
    field = PanelField([circle_nodes((0.0, 0.0), 1.0, 96), circle_nodes((9.0, 4.0), 2.5, 64)],
                       free_stream=(0.9, -0.4), sources=[((-6.0, 1.0), 5.0)], sinks=[((20.0, 3.0), 7.0)])
    rng = make_rng(2, "test-panel")
    theta = rng.uniform(0.0, 2.0 * np.pi, 10000)
    radius = rng.choice([1.2, 1.99, 2.01, 2.2, 6.0], 10000)
    ring = np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])
    points = np.vstack([ring, (9.0, 4.0) + 2.5 * ring])
    _assert_matches_reference(field, points)


def test_single_point_gives_same_result_as_batch():
    field = build_field(load_scenario(PAPER))
    rng = make_rng(3, "test-panel")
    points = rng.uniform([-70.0, -40.0], [110.0, 110.0], (20000, 2))
    batched = field.velocity(points)
    for k in (0, 17, 4242, 19999):
        single = field.velocity(points[k])
        assert single.shape == (2,)
        np.testing.assert_allclose(single, batched[k], rtol=1e-12, atol=1e-14)


# -- linearity and conditioning ---------------------------------------------------------------

def _two_circles(free_stream, sources=(), sinks=()):
    return PanelField([circle_nodes((0.0, 0.0), 1.0, 12), circle_nodes((4.0, 1.5), 1.5, 17)],
                      free_stream=free_stream, sources=sources, sinks=sinks)


def test_strengths_scale_linearly_with_free_stream():
    base = _two_circles((1.0, 0.3)).strengths
    np.testing.assert_allclose(_two_circles((2.5, 0.75)).strengths, 2.5 * base, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_two_circles((-1.0, -0.3)).strengths, -base, rtol=1e-12, atol=1e-12)
    other = _two_circles((-0.2, 0.8)).strengths
    np.testing.assert_allclose(_two_circles((0.8, 1.1)).strengths, base + other, rtol=1e-10, atol=1e-12)


def test_strengths_superpose_free_stream_and_source_sink():
    src, snk = [((-5.0, 0.0), 8.0)], [((9.0, 2.0), 3.0)]
    both = _two_circles((1.0, 0.3), src, snk).strengths
    parts = _two_circles((1.0, 0.3)).strengths + _two_circles((0.0, 0.0), src, snk).strengths
    np.testing.assert_allclose(both, parts, rtol=1e-10, atol=1e-12)


def test_well_separated_circles_have_no_circulation():
    field = PanelField([circle_nodes((0.0, 0.0), 1.0, 40), circle_nodes((14.0, 14.0), 1.5, 40)],
                       free_stream=(1.0, 0.3))
    np.testing.assert_allclose(field.circulations(), 0.0, atol=1e-8)
    assert np.max(np.abs(field.strengths)) > 0.01  # the panels do carry vorticity


def test_condition_number_finite_and_above_one():
    field = _two_circles((1.0, 0.3))
    assert np.isfinite(field.condition_number)
    assert field.condition_number > 1.0
    # the 1-norm condition number, exact at these sizes (flowform.linalg.condition_1)
    assert field.condition_number == pytest.approx(np.linalg.cond(field.influence_matrix, 1), rel=1e-10)
    kappa_2 = np.linalg.cond(field.influence_matrix)
    assert kappa_2 / field.n_panels <= field.condition_number <= field.n_panels * kappa_2


# -- signs and singular points ----------------------------------------------------------------

def test_positive_vortex_turns_clockwise():
    # One panel in a stream at positive incidence: a single vortex of strength pi c U sin(a) > 0.
    chord, speed, alpha = 1.0, 2.0, 0.3
    field = PanelField([plate_nodes(chord, 1)], free_stream=(speed * np.cos(alpha), speed * np.sin(alpha)))
    gamma = field.strengths[0]
    assert gamma > 0.0
    q = field.vortex_points[0]
    d = 0.7
    probes = q + d * np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]])
    induced = field.velocity(probes) - field.background_velocity(probes)
    speed_at_d = gamma / (2.0 * np.pi * d)
    # clockwise: +x above, -x below, -y to the right, +y to the left
    expected = speed_at_d * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    np.testing.assert_allclose(induced, expected, rtol=1e-12, atol=1e-15)


def test_velocity_at_singular_points_is_finite():
    field = build_field(load_scenario(PAPER))
    specials = np.vstack([field.vortex_points, [s for s, _ in field.sources], [g for g, _ in field.sinks]])
    for point in specials:
        vel = field.velocity(point)
        assert np.all(np.isfinite(vel))
        # the singular term itself contributes 0: the rest is the sum over the other elements
        np.testing.assert_allclose(vel, reference_velocity(field, point[None])[0], rtol=1e-12, atol=1e-12)
    batched = field.velocity(field.vortex_points)
    assert np.all(np.isfinite(batched))


def test_bad_boundaries_are_rejected():
    with pytest.raises(ValueError, match="zero-length panel"):
        PanelField([np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])])
    with pytest.raises(ValueError, match="boundary 0"):
        PanelField([np.array([[0.0, 0.0]])])
