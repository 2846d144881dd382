"""The formation view's geometry (flowform_rerun/formation.py): leader frame, the estimated
leader's position and covariance, the 2-sigma ellipses, the view's bounds.  Pure numpy."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import paper_scenario

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform_rerun.formation import (
    ellipses,
    estimated_leader,
    nominal_bounds,
    rings,
    rotate_covariance,
    to_leader_frame,
)


def test_leader_frame_puts_the_leader_at_the_origin_heading_up() -> None:
    leader = np.array([[3.0, -2.0, 0.7], [-1.0, 5.0, -2.5]])
    ahead = leader[:, :2] + 2.0 * np.column_stack([np.cos(leader[:, 2]), np.sin(leader[:, 2])])
    right = leader[:, :2] + 1.5 * np.column_stack([np.sin(leader[:, 2]), -np.cos(leader[:, 2])])
    assert np.allclose(to_leader_frame(leader, leader[:, :2]), 0.0)
    assert np.allclose(to_leader_frame(leader, ahead), [[0.0, 2.0]] * 2)
    assert np.allclose(to_leader_frame(leader, right), [[1.5, 0.0]] * 2)


def test_estimated_leader_is_where_rho_and_phi_point() -> None:
    """A perfect estimate (true rho, phi) puts the leader where it is."""
    rng = np.random.default_rng(3)
    lead = np.column_stack([rng.uniform(-5, 5, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    foll = np.column_stack([rng.uniform(-5, 5, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    rho, phi, _ = relative_state(lead, foll)
    centre, _ = estimated_leader(foll, rho, phi, np.zeros((20, 2, 2)))
    assert np.allclose(centre, lead[:, :2])


def test_position_covariance_has_the_analytic_axes_and_matches_sampling() -> None:
    """S = diag(s_rho^2, s_phi^2): the ellipse's semi-axes are 2 s_rho along the line of sight
    and 2 rho s_phi across it; for small errors the linearised covariance matches samples."""
    foll = np.array([[1.0, 2.0, 0.4]])
    rho, phi = np.array([3.0]), np.array([-1.2])
    s_rho, s_phi = 0.05, 0.01
    centre, cov = estimated_leader(foll, rho, phi, np.diag([s_rho**2, s_phi**2])[None])
    lam = foll[0, 2] + np.pi / 2 + phi[0]
    along, across = np.array([np.cos(lam), np.sin(lam)]), np.array([-np.sin(lam), np.cos(lam)])
    contour = ellipses(centre, cov)[0] - centre[0]
    assert np.max(contour @ along) == pytest.approx(2 * s_rho, rel=1e-3)
    assert np.max(contour @ across) == pytest.approx(2 * rho[0] * s_phi, rel=1e-3)

    rng = np.random.default_rng(11)
    k = 200_000
    r = rho[0] + s_rho * rng.standard_normal(k)
    p = phi[0] + s_phi * rng.standard_normal(k)
    world = foll[0, :2] + r[:, None] * np.column_stack([np.cos(foll[0, 2] + np.pi / 2 + p),
                                                        np.sin(foll[0, 2] + np.pi / 2 + p)])
    assert np.allclose(np.cov(world.T), cov[0], rtol=0.03, atol=1e-7)


def test_ellipse_points_are_on_the_two_sigma_contour_in_any_frame() -> None:
    rng = np.random.default_rng(5)
    a = rng.standard_normal((6, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(2)
    angle = rng.uniform(-np.pi, np.pi, 6)
    turned = rotate_covariance(cov, angle)
    centre = rng.standard_normal((6, 2))
    for c, p, pts in zip(centre, turned, ellipses(centre, turned), strict=True):
        d = pts - c
        assert np.allclose(np.einsum("ki,ij,kj->k", d, np.linalg.inv(p), d), 4.0)
        assert np.allclose(pts[0], pts[-1])   # closed
    # a rotated covariance has the same eigenvalues
    assert np.allclose(np.linalg.eigvalsh(turned), np.linalg.eigvalsh(cov))


def test_rings_have_the_radius() -> None:
    ring = rings(np.array([[1.0, -1.0]]), 0.2)[0]
    assert np.allclose(np.hypot(ring[:, 0] - 1.0, ring[:, 1] + 1.0), 0.2)


@pytest.mark.parametrize("followers", [2, 9])
def test_nominal_bounds_hold_the_formation(followers: int) -> None:
    """The view opens on every slot of the held formation (each follower at rho_d, phi_d
    from its leader, all headed as the leader), whole discs in view."""
    scenario = paper_scenario().with_overrides(followers=followers)
    (x0, x1), (y0, y1) = nominal_bounds(scenario)
    theta = 0.3
    poses = [np.array([0.0, 0.0, theta])]
    for spec in scenario.followers:   # place follower i so that it sees its leader at (rho_d, phi_d)
        lam = theta + np.pi / 2 + spec.bearing
        poses.append(np.array([*(poses[-1][:2] - spec.distance * np.array([np.cos(lam), np.sin(lam)])), theta]))
        rho, phi, _ = relative_state(poses[-2], poses[-1])
        assert rho == pytest.approx(spec.distance) and wrap(phi - spec.bearing) == pytest.approx(0.0, abs=1e-12)
    local = to_leader_frame(np.repeat(poses[0][None], len(poses), axis=0), np.array(poses)[:, :2])
    radius = scenario.robot_radius
    assert np.all((x0 + radius < local[:, 0]) & (local[:, 0] < x1 - radius)
                  & (y0 + radius < local[:, 1]) & (local[:, 1] < y1 - radius))
    # up close: the held formation fills a good part of the view
    span = np.ptp(local, axis=0).max()
    assert max(x1 - x0, y1 - y0) < span + 2 * (0.3 * span + 1.0 + 2 * radius) + 1e-9
