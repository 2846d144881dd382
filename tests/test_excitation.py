"""The observability-aware bearing excitation (excitation.py), against the geometry it is
derived from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowform.control import SmoothFormationControl, TransientParams
from flowform.conventions import BEARING_REFERENCE, wrap
from flowform.excitation import (
    BearingExcitation,
    ExcitationParams,
    SweepWindow,
    range_sensitivity,
    sweep_bound,
    sweep_gain,
)
from flowform.kinematics import relative_state, step_pose


def los_angle(leader: np.ndarray, follower: np.ndarray) -> float:
    return math.atan2(leader[1] - follower[1], leader[0] - follower[0])


def test_bearing_sensitivity_to_the_initial_range_is_the_swept_angle_over_the_range():
    """d phi(t) / d rho(0) = sin(lam(0) - lam(t)) / rho(t): perturb the start along the line of
    sight, drive both pairs with the same inputs, compare by finite differences."""
    tc, eps = 0.01, 1e-6
    leader0, follower0 = np.array([2.0, 1.0, 0.4]), np.array([0.0, 0.0, 0.1])
    u0 = (leader0[:2] - follower0[:2]) / np.linalg.norm(leader0[:2] - follower0[:2])
    nudged = leader0.copy()
    nudged[:2] += eps * u0  # the distance grows by eps, the bearing does not change
    lam0 = los_angle(leader0, follower0)
    a, b, f = leader0.copy(), nudged.copy(), follower0.copy()
    checked = 0
    for k in range(1, 801):
        u_l, u_f = (0.8, 0.3 * math.sin(0.01 * k)), (0.6, -0.4 * math.cos(0.013 * k))
        a, b, f = step_pose(a, *u_l, tc), step_pose(b, *u_l, tc), step_pose(f, *u_f, tc)
        if k % 100 == 0:
            rho, phi, _ = relative_state(a, f)
            numeric = wrap(relative_state(b, f)[1] - phi) / eps
            assert numeric == pytest.approx(float(range_sensitivity(lam0, los_angle(a, f), rho)), rel=1e-4, abs=1e-6)
            checked += 1
    assert checked == 8


def test_sweep_bound_is_the_best_reference_angle():
    rng = np.random.default_rng(1)
    los = 0.7 + 0.2 * rng.standard_normal(300)
    mus = np.linspace(-np.pi, np.pi, 200001)
    best = min(np.sum(np.sin(los[None, :] - mus[:, None]) ** 2, axis=1))
    assert sweep_bound(los, 0.9, 0.03) == pytest.approx(0.9 * math.sqrt(0.03) / math.sqrt(best), rel=1e-6)
    # a line of sight that does not turn says nothing about the distance
    assert sweep_bound(np.full(100, 0.3), 1.0, 0.03) == math.inf
    # +-a in equal parts: S = N sin^2 a
    two = np.array([0.2, -0.2] * 50)
    assert sweep_bound(two, 1.0, 0.03) == pytest.approx(math.sqrt(0.03) / math.sqrt(100 * math.sin(0.2) ** 2))


def test_the_sliding_window_equals_the_bound_of_its_last_samples():
    window = SweepWindow(50)
    angles = np.cumsum(np.random.default_rng(2).normal(0, 0.05, 180))
    for k, lam in enumerate(angles):
        window.push(float(lam))
        last = angles[max(0, k - 49):k + 1]
        assert window.bound(1.2, 0.03) == pytest.approx(sweep_bound(last, 1.2, 0.03), rel=1e-9)


def test_a_bearing_offset_sweeps_the_line_of_sight_through_the_derived_low_pass():
    """Straight leader, follower on the smooth law tracking phi_d + A sin(Omega t): the
    leader-frame bearing delta = phi - alpha swings by A * sweep_gain (first order)."""
    tc, amp, period = 0.01, 0.1, 6.0
    rho_d, phi_d, v_l = 0.9, -math.pi / 4, 1.0
    law = SmoothFormationControl((0.15, 0.25), 5.0, 5.0, 0.1, TransientParams(max_acceleration=50.0,
                                 max_angular_acceleration=50.0, knee=0.99), tc)
    leader = np.array([0.0, 0.0, 0.0])
    sight = BEARING_REFERENCE + phi_d
    follower = np.array([-rho_d * math.cos(sight), -rho_d * math.sin(sight), 0.0])
    previous, deltas = (v_l, 0.0), []
    w = 2 * math.pi / period
    for k in range(int(60.0 / tc)):
        t = k * tc
        s = relative_state(leader, follower)
        previous = law.command(s, (v_l, 0.0), (rho_d, phi_d + amp * math.sin(w * t)), (0.0, amp * w * math.cos(w * t)),
                               previous)
        if t > 30.0:
            deltas.append(wrap(s[1] - s[2]))
        leader, follower = step_pose(leader, v_l, 0.0, tc), step_pose(follower, *previous, tc)
    swing = (max(deltas) - min(deltas)) / 2
    assert swing == pytest.approx(amp * sweep_gain(v_l, rho_d, phi_d, period), rel=0.1)


def test_the_excitation_starts_when_the_sweep_is_poor_and_ends_at_a_period_boundary():
    params = ExcitationParams(enabled=True, amplitude=0.25, period=2.0, window=5.0, sigma_on=0.08, sigma_off=0.05)
    tc = 0.01
    exc = BearingExcitation(params, tc, 0.03)
    offsets, actives = [], []
    for k in range(1500):
        t = k * tc
        phi = -0.8 + (offsets[-1] if offsets else 0.0)  # the LOS turns only with the offset
        a, _ = exc.offset(t, 0.9, phi, 0.0)
        offsets.append(a)
        actives.append(exc.active)
    offsets = np.array(offsets)
    assert actives[0]  # nothing swept yet: on from the start
    assert np.max(np.abs(offsets)) <= 0.25 + 1e-12
    stops = [k for k in range(1, len(actives)) if actives[k - 1] and not actives[k]]
    assert stops, "it never stopped"
    for k in stops:  # it stops after whole periods, where the offset is back at 0
        assert abs(offsets[k - 1]) < 0.25 * 2 * math.pi * tc / 2.0 + 1e-9
    disabled = BearingExcitation(ExcitationParams(enabled=False), tc, 0.03)
    assert disabled.offset(0.0, 1.0, 0.0, 0.0) == (0.0, 0.0)
