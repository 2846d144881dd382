"""The smooth transient of the formation law (control.py): turning round, hysteresis at the
singular set, smooth saturation and slew limits; setpoint references (reference.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from flowform.control import (
    TRACK,
    TURN,
    SmoothFormationControl,
    TransientParams,
    formation_command,
    linearising_command,
    slew,
    smooth_saturation,
)
from flowform.conventions import wrap
from flowform.kinematics import relative_rates, relative_state, step_pose
from flowform.metrics import v_sign_changes
from flowform.reference import SetpointReference, blend

GAINS = (0.15, 0.25)


def simulate(follower_start: np.ndarray, desired: tuple[float, float], seconds: float,
             leader_input=(1.0, 0.0), tc: float = 0.01, reference: SetpointReference | None = None,
             previous: tuple[float, float] = (0.0, 0.0)):
    """True-state closed loop with the smooth law: (T, 2) commands, (T, 3) states, modes."""
    law = SmoothFormationControl(GAINS, 2.0, 3.0, 0.1, TransientParams(), tc)
    leader, follower = np.array([0.0, 0.0, 0.0]), follower_start.copy()
    commands, states, modes = [], [], []
    for k in range(int(seconds / tc)):
        s = relative_state(leader, follower)
        if reference is None:
            d, rate = desired, (0.0, 0.0)
        else:
            r = reference.at(k * tc)
            d, rate = r[:2], r[2:]
        previous = law.command(s, leader_input, d, rate, previous)
        commands.append(previous)
        states.append(s)
        modes.append(law.mode)
        leader = step_pose(leader, *leader_input, tc)
        follower = step_pose(follower, *previous, tc)
    return np.array(commands), np.array(states), modes


def test_smooth_saturation_is_the_identity_below_the_knee_and_c1_bounded_above():
    x = np.linspace(-10, 10, 20001)
    y = smooth_saturation(x, 2.0, 0.8)
    inside = np.abs(x) <= 1.6
    assert np.array_equal(y[inside], x[inside])
    assert np.all(np.abs(y) <= 2.0)
    slope = np.diff(y) / np.diff(x)
    assert np.max(np.abs(np.diff(slope))) < 0.01  # O(dx) everywhere: no kink (a kink would jump by ~1)
    assert np.all(slope >= 0)
    assert smooth_saturation(100.0, 2.0) == pytest.approx(2.0, abs=1e-9)


def test_slew_moves_at_most_the_step():
    assert slew(0.0, 1.0, 0.02) == pytest.approx(0.02)
    assert slew(0.0, -0.01, 0.02) == pytest.approx(-0.01)
    assert np.allclose(slew(np.zeros(2), np.array([1.0, -1.0]), 0.1), [0.1, -0.1])


def test_tracking_mode_is_the_papers_law_away_from_the_singular_set():
    rng = np.random.default_rng(3)
    for _ in range(200):
        state = (rng.uniform(0.5, 3.0), rng.uniform(-2.8, -0.3), rng.uniform(-1, 1))
        lead = (rng.uniform(0, 1), rng.uniform(-0.5, 0.5))
        desired = (0.9, rng.uniform(-2.5, -0.6))
        v, w = linearising_command(state, lead, desired, (0.0, 0.0), GAINS, -1.0, 0.1)
        pv, pw = formation_command(state, lead, desired, GAINS, 1e9, 1e9, 0.1)
        assert (float(v), float(w)) == pytest.approx((pv, pw), rel=1e-12, abs=1e-12)


def test_linearising_command_works_on_arrays():
    rho, phi, alpha = np.array([1.0, 2.0]), np.array([-1.0, -2.0]), np.array([0.1, -0.2])
    v, w = linearising_command((rho, phi, alpha), (0.8, 0.0), (0.9, -np.pi / 2), (0.0, 0.0), GAINS, -1.0, 0.1)
    for k in range(2):
        vk, wk = linearising_command((rho[k], phi[k], alpha[k]), (0.8, 0.0), (0.9, -np.pi / 2), (0.0, 0.0),
                                     GAINS, -1.0, 0.1)
        assert (v[k], w[k]) == pytest.approx((float(vk), float(wk)))


@pytest.mark.parametrize("start_heading", [0.0, 0.5, -0.5, -1.5])  # the leader behind it
def test_a_follower_ahead_of_its_leader_turns_round_without_chattering(start_heading):
    """R3's situation: the leader behind it. The law turns in place, then tracks; v never
    flips sign, commands move at most the slew step per tick, the formation converges."""
    desired = (0.9, -np.pi / 2)  # leader straight ahead
    start = np.array([3.0, -1.0, start_heading])  # ahead of a leader driving along +x
    commands, states, modes = simulate(start, desired, seconds=60.0)
    assert modes[0] == TURN and modes[-1] == TRACK
    switches = sum(1 for a, b in itertools.pairwise(modes) if a != b)
    assert switches == 1  # into track once, never back (the hysteresis argument)
    assert v_sign_changes(commands[:, 0]) <= 1
    steps = np.abs(np.diff(commands, axis=0))
    assert np.max(steps[:, 0]) <= 2.0 * 0.01 + 1e-12 and np.max(steps[:, 1]) <= 6.0 * 0.01 + 1e-12
    rho_err, phi_err = states[-1, 0] - desired[0], wrap(states[-1, 1] - desired[1])
    assert abs(rho_err) < 0.02 and abs(phi_err) < 0.02


def test_turning_time_is_within_the_derived_bound():
    """Leaves the turn within pi / (w_t - v_L / rho) + w_t / alpha_max (control.py)."""
    p = TransientParams()
    start = np.array([4.0, 0.0, 0.0])  # leader 4 m straight behind
    _, states, modes = simulate(start, (0.9, -np.pi / 2), seconds=10.0)
    turn_ticks = modes.index(TRACK)
    rho_min = states[:turn_ticks, 0].min()
    bound = math.pi / (p.turn_rate - 1.0 / rho_min) + p.turn_rate / p.max_angular_acceleration
    assert 0 < turn_ticks * 0.01 <= bound


def test_noise_at_the_singular_set_does_not_make_the_speed_flip():
    """Estimates dithering across phi = 0 (leader abeam): the paper's law flips v between
    its bounds, the smooth law does not."""
    rng = np.random.default_rng(0)
    law = SmoothFormationControl(GAINS, 2.0, 3.0, 0.1, TransientParams(), 0.01)
    previous, smooth, paper = (0.0, 0.0), [], []
    for _ in range(400):
        state = (1.5, float(rng.normal(0.0, 0.05)), 0.0)
        previous = law.command(state, (1.0, 0.0), (0.9, -np.pi / 2), (0.0, 0.0), previous)
        smooth.append(previous[0])
        paper.append(formation_command(state, (1.0, 0.0), (0.9, -np.pi / 2), GAINS, 2.0, 3.0, 0.1)[0])
    assert v_sign_changes(np.array(paper)) > 50
    assert v_sign_changes(np.array(smooth)) <= 1


def test_blend_is_a_minimum_jerk_quintic():
    assert blend(0.0) == (0.0, 0.0) and blend(1.0) == (1.0, 0.0)
    s, ds = blend(0.5)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875)
    h = 1e-6
    for tau in (0.1, 0.37, 0.8):
        assert blend(tau)[1] == pytest.approx((blend(tau + h)[0] - blend(tau - h)[0]) / (2 * h), rel=1e-6)


def test_reference_moves_smoothly_and_the_short_way():
    ref = SetpointReference(0.9, -3.0, 10.0)
    ref.change(5.0, 1.5, 3.0)  # across +-pi: the short way is 0.28 rad, not 6 rad
    assert ref.at(5.0)[:2] == pytest.approx((0.9, -3.0))
    assert ref.at(15.0)[:2] == pytest.approx((1.5, 3.0))
    phis = np.array([ref.at(t)[1] for t in np.linspace(5, 15, 101)])
    assert np.max(np.abs(wrap(np.diff(phis)))) < 0.01
    rho_rate = np.array([ref.at(t)[2] for t in np.linspace(5, 15, 101)])
    assert np.max(rho_rate) == pytest.approx(1.875 * 0.6 / 10.0, rel=1e-3)
    # a change during a transition starts where the reference is
    mid = ref.at(10.0)
    ref.change(10.0, 1.0, 2.5)
    assert ref.at(10.0)[:2] == pytest.approx(mid[:2])


def test_the_feed_forward_tracks_a_moving_reference_exactly():
    """With rho_d' and phi_d' fed forward, an unsaturated follower that starts on the reference
    stays on it through the whole transition (errors at rounding level)."""
    ref = SetpointReference(0.9, -np.pi / 2, 10.0)
    ref.change(0.0, 1.8, -np.pi / 4)
    leader = np.array([0.0, 0.0, 0.0])
    # start exactly on the slot: the leader at (0.9, -pi/2) from a follower with the same heading
    start = np.array([-0.9, 0.0, 0.0])
    assert relative_state(leader, start)[:2] == pytest.approx((0.9, -np.pi / 2))
    tc = 0.001
    _, states, modes = simulate(start, None, seconds=12.0, tc=tc, reference=ref, leader_input=(0.5, 0.0),
                                previous=(0.5, 0.0))  # moving with the leader, as in formation
    desired = np.array([ref.at(k * tc)[:2] for k in range(len(states))])
    assert set(modes) == {TRACK}
    assert np.max(np.abs(states[:, 0] - desired[:, 0])) < 5e-3
    assert np.max(np.abs(wrap(states[:, 1] - desired[:, 1]))) < 5e-3


def test_relative_rates_hold_for_the_turn_in_place():
    # v_F = 0: phi' = -v_L cos(delta) / rho - omega_F, the rate the turning bound uses
    s = np.array([2.0, 1.0, 0.3])
    rates = relative_rates(s, (1.0, 0.0), (0.0, 2.5))
    assert rates[1] == pytest.approx(-math.cos(1.0 - 0.3) / 2.0 - 2.5)


def test_the_direction_of_travel_has_hysteresis():
    """Near-zero speeds with noise (a cascade starting from rest) do not flip v; a real
    reversal (the law asking for more than reverse_speed backwards) is followed."""
    rng = np.random.default_rng(5)
    law = SmoothFormationControl(GAINS, 2.0, 3.0, 0.1, TransientParams(), 0.01)
    previous, vs = (0.0, 0.0), []
    for k in range(600):
        # leader at rest ahead; the estimated distance dithers around rho_d (law |v| ~ 0.03 m/s);
        # then the follower is 2.95 m too close (law v = -k1 * 2.95 = -0.44 m/s)
        rho = 0.9 + float(rng.normal(0, 0.2)) if k < 400 else -2.0
        state = (max(rho, 0.05), -np.pi / 2, 0.0)
        previous = law.command(state, (0.0, 0.0), (0.9 if k < 400 else 3.0, -np.pi / 2), (0.0, 0.0), previous)
        vs.append(previous[0])
    vs = np.array(vs)
    assert v_sign_changes(vs[:400]) == 0 and np.max(np.abs(vs[:400])) <= 0.15 + 0.02
    assert vs[-1] < -0.15  # the reversal is followed
