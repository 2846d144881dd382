"""The bearing-only UKF (estimator.py)."""

from __future__ import annotations

import numpy as np

from flowform.conventions import wrap
from flowform.estimator import UT_X, UT_Z, RelativeStateEstimator, mean_x, mean_z, residual_x, residual_z
from flowform.kinematics import line_of_sight_rate, relative_state, step_pose
from flowform.randomness import make_rng
from flowform.scenario import DEFAULTS

PARAMS = dict(DEFAULTS["estimator"])
H = PARAMS["bearing_noise_var"]  # the paper's 3e-2 rad^2


def run_filter(leader_input, follower_input, leader, follower, seconds, guess, tc=0.01, seed=0):
    """Drive two robots with fixed inputs; filter noisy (phi, alpha). Returns truth, estimates, sigma_rho."""
    rng = make_rng(seed, "test-estimator")
    noise = np.sqrt(H)
    truth, est, sig = [], [], []
    ukf = None
    for _ in range(int(seconds / tc)):
        s = np.array(relative_state(leader, follower))
        y = (wrap(s[1] + noise * rng.standard_normal()), wrap(s[2] + noise * rng.standard_normal()))
        if ukf is None:
            ukf = RelativeStateEstimator(tc, y, guess, PARAMS)
        else:
            ukf.predict(leader_input, follower_input)
            ukf.update(y)
        truth.append(s)
        est.append(ukf.x.copy())
        sig.append(np.sqrt(ukf.P[0, 0]))
        leader = step_pose(leader, *leader_input, tc)
        follower = step_pose(follower, *follower_input, tc)
    return np.array(truth), np.array(est), np.array(sig)


def test_vectorised_unscented_transform_equals_filterpys():
    """Against filterpy's own loop, on sigma points whose angles straddle +-pi."""
    from filterpy.kalman import MerweScaledSigmaPoints, unscented_transform

    rng = np.random.default_rng(3)
    points = MerweScaledSigmaPoints(3, alpha=0.5, beta=2.0, kappa=0.0, subtract=residual_x)
    for _ in range(50):
        x = np.array([rng.uniform(0.5, 5.0), rng.choice([3.1, -3.1, 0.2]), rng.uniform(-np.pi, np.pi)])
        a = rng.normal(size=(3, 3)) * 0.3
        sigmas = points.sigma_points(x, a @ a.T + 1e-3 * np.eye(3))
        sigmas[:, 1:] = (sigmas[:, 1:] + np.pi) % (2 * np.pi) - np.pi  # as the process model may leave them
        q = np.diag([1e-3, 2e-3, 3e-3])
        want = unscented_transform(sigmas, points.Wm, points.Wc, q, mean_x, residual_x)
        got = UT_X(sigmas.copy(), points.Wm, points.Wc, q, mean_x, residual_x)
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-12)
        z = sigmas[:, 1:].copy()
        want = unscented_transform(z, points.Wm, points.Wc, None, mean_z, residual_z)
        got = UT_Z(z.copy(), points.Wm, points.Wc, None, mean_z, residual_z)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-12)


def test_residuals_and_means_wrap():
    a, b = np.array([1.0, 3.1, -3.1]), np.array([1.0, -3.1, 3.1])
    np.testing.assert_allclose(residual_x(a, b), [0.0, 6.2 - 2 * np.pi, 2 * np.pi - 6.2], atol=1e-12)
    np.testing.assert_allclose(residual_z(a[1:], b[1:]), [6.2 - 2 * np.pi, 2 * np.pi - 6.2], atol=1e-12)
    sigmas = np.array([[1.0, 3.1, -3.1], [3.0, -3.1, 3.1]])
    m = mean_x(sigmas, np.array([0.5, 0.5]))
    assert m[0] == 2.0
    assert abs(abs(m[1]) - np.pi) < 1e-9 and abs(abs(m[2]) - np.pi) < 1e-9  # not 0: the circular mean


def test_angles_are_tracked_across_plus_minus_pi():
    """The follower spins in place and the leader circles: phi and alpha cross +-pi many times."""
    truth, est, _ = run_filter((0.3, 0.4), (0.0, -0.6), np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]),
                               seconds=40.0, guess=1.5)
    crossings = np.sum(np.abs(np.diff(truth[:, 1])) > np.pi) + np.sum(np.abs(np.diff(truth[:, 2])) > np.pi)
    assert crossings >= 6
    after = slice(300, None)
    err_phi = np.abs(wrap(est[after, 1] - truth[after, 1]))
    err_alpha = np.abs(wrap(est[after, 2] - truth[after, 2]))
    # the measurement noise is 0.17 rad (1 sigma); the filtered angles stay well inside it
    assert err_phi.max() < 0.25 and err_alpha.max() < 0.25
    assert np.sqrt(np.mean(err_phi ** 2)) < 0.08
    assert np.all(np.abs(est[:, 1:]) <= np.pi)


def test_distance_converges_from_a_wrong_guess_when_the_leader_turns():
    """A turning leader makes rho observable: the estimate converges from half the truth."""
    leader, follower = np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0])
    truth, est, sig = run_filter((0.8, 0.5), (0.3, 0.0), leader, follower, seconds=30.0, guess=1.0)
    late = slice(int(20 / 0.01), None)
    assert abs(est[0, 0] - truth[0, 0]) > 0.9  # started wrong
    assert np.max(np.abs(est[late, 0] - truth[late, 0])) < 0.15
    assert sig[-1] < 0.15  # and the filter knows it learned (sigma_rho from 1.0)


def test_distance_is_unobservable_in_parallel_straight_motion():
    """Same velocity, no turning: bearings carry no range information; the indicator says so."""
    leader, follower = np.array([0.6, 0.6, 0.0]), np.array([0.0, 0.0, 0.0])
    u = (0.8, 0.0)
    truth, est, sig = run_filter(u, u, leader, follower, seconds=20.0, guess=0.5)
    assert np.all(np.abs(np.diff(truth[:, 0])) < 1e-9)  # rho is constant
    assert abs(est[-1, 0] - truth[-1, 0]) > 0.2  # the guess is not corrected
    assert sig[-1] > 0.4  # and it knows it has not (compare < 0.15 when the leader turns)
    assert line_of_sight_rate(truth[-1], u, u) < 1e-9
    # while a turning leader gives a clearly non-zero indicator
    assert line_of_sight_rate(np.array([1.0, -np.pi / 4, 0.5]), (0.8, 0.5), (0.8, 0.0)) > 0.1


def test_process_model_is_an_euler_step_of_the_kinematics_rates_with_a_distance_floor():
    """The filter propagates with kinematics.relative_rates itself: s + dt f(s), rho >= RHO_MIN
    inside f, for all sigma points at once and for one state alike."""
    from flowform.estimator import RHO_MIN, process_model
    from flowform.kinematics import relative_rates

    rng = make_rng(3, "test-estimator")
    sigmas = np.column_stack([rng.uniform(0.0, 3.0, 40), rng.uniform(-np.pi, np.pi, (40, 2))])
    sigmas[:5, 0] = [0.0, 0.01, RHO_MIN, 0.049, -0.2]  # below the floor, and a negative guess
    u_l, u_f, dt = (0.8, 0.2), (1.1, -0.5), 0.01
    got = process_model(sigmas, dt, u_l, u_f)
    for s, g in zip(sigmas, got, strict=True):
        at = np.array([max(s[0], RHO_MIN), s[1], s[2]])
        np.testing.assert_array_equal(g, s + dt * relative_rates(at, u_l, u_f))
        np.testing.assert_array_equal(process_model(s, dt, u_l, u_f), g)
    assert np.all(np.isfinite(got))
