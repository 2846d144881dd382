"""The relative kinematics (kinematics.py) against world-frame geometry."""

from __future__ import annotations

import numpy as np
import pytest

from flowform.conventions import wrap
from flowform.kinematics import (
    control_matrices,
    leader_drift,
    relative_rates,
    relative_state,
    step_pose,
)
from flowform.randomness import make_rng


def exact_pose(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Exact unicycle flow over dt at constant (v, omega) (an arc)."""
    x, y, th = pose
    if abs(omega) < 1e-12:
        return np.array([x + v * dt * np.cos(th), y + v * dt * np.sin(th), th])
    return np.array([x + v / omega * (np.sin(th + omega * dt) - np.sin(th)),
                     y - v / omega * (np.cos(th + omega * dt) - np.cos(th)), th + omega * dt])


def test_relative_state_geometry():
    # Leader 1 m straight ahead of a follower heading +x: phi = -pi/2 (= 3pi/2, the paper's queue).
    rho, phi, alpha = relative_state(np.array([1.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.0]))
    assert rho == pytest.approx(1.0)
    assert phi == pytest.approx(-np.pi / 2)
    assert alpha == pytest.approx(0.3)
    # 45 degrees to the front-left: phi = -pi/4 (= 7pi/4).
    _, phi, _ = relative_state(np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    assert phi == pytest.approx(-np.pi / 4)
    # Directly to the left (local +y): phi = 0; the follower's heading rotates the frame.
    _, phi, _ = relative_state(np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    assert phi == pytest.approx(0.0)
    _, phi, _ = relative_state(np.array([-2.0, 0.0, 0.0]), np.array([0.0, 0.0, np.pi / 2]))
    assert phi == pytest.approx(0.0, abs=1e-12)


def test_rates_match_finite_differences_of_integrated_world_poses():
    """d/dt of relative_state along exact unicycle motions equals relative_rates."""
    rng = make_rng(0, "test-kinematics")
    h = 1e-5
    checked = 0
    while checked < 500:
        leader = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
        follower = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
        u_l = (rng.uniform(-2, 2), rng.uniform(-2, 2))
        u_f = (rng.uniform(-2, 2), rng.uniform(-2, 2))
        s0 = np.array(relative_state(leader, follower))
        if s0[0] < 0.5:
            continue
        plus = np.array(relative_state(exact_pose(leader, *u_l, h), exact_pose(follower, *u_f, h)))
        minus = np.array(relative_state(exact_pose(leader, *u_l, -h), exact_pose(follower, *u_f, -h)))
        fd = np.array([plus[0] - minus[0], wrap(plus[1] - minus[1]), wrap(plus[2] - minus[2])]) / (2 * h)
        model = np.array(relative_rates(s0, u_l, u_f))
        np.testing.assert_allclose(fd, model, rtol=1e-5, atol=1e-6)
        checked += 1


def test_rates_and_relative_state_of_a_batch_equal_those_of_each_row():
    """The (K, 3) forms the filter and the views use are the one-state functions, row by row."""
    rng = make_rng(2, "test-kinematics")
    leaders = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    followers = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    rho, phi, alpha = relative_state(leaders, followers)
    rows = np.array([relative_state(a, b) for a, b in zip(leaders, followers, strict=True)])
    assert np.array_equal(np.column_stack([rho, phi, alpha]), rows)
    u_l, u_f = (0.7, -0.3), (1.1, 0.4)
    batch = relative_rates(rows, u_l, u_f)
    assert np.array_equal(batch, np.array([relative_rates(s, u_l, u_f) for s in rows]))


def test_control_matrices_reproduce_rates():
    rng = make_rng(1, "test-kinematics")
    for _ in range(100):
        s = np.array([rng.uniform(0.3, 4), rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)])
        u_l, u_f = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        a, b = control_matrices(s)
        np.testing.assert_allclose(a @ u_l + b @ u_f, relative_rates(s, u_l, u_f)[:2], rtol=1e-12, atol=1e-12)
        assert np.linalg.det(b) == pytest.approx(-np.sin(s[1]))
        np.testing.assert_allclose(leader_drift(s, u_l), a @ u_l, rtol=1e-12, atol=1e-15)


def test_euler_step_is_first_order():
    pose = np.array([1.0, -2.0, 0.7])
    errors = [np.linalg.norm(step_pose(pose, 1.0, 0.8, dt)[:2] - exact_pose(pose, 1.0, 0.8, dt)[:2])
              for dt in (0.02, 0.01)]
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)  # local error O(dt^2)
    assert step_pose(np.array([0.0, 0.0, 3.1]), 0.0, 1.0, 0.1)[2] < 0  # heading wraps past pi
