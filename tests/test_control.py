"""Feedback-linearising formation control (control.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowform.control import formation_command
from flowform.conventions import wrap
from flowform.kinematics import relative_state, step_pose


def simulate(k1: float, k2: float, leader_input: tuple[float, float], desired: tuple[float, float],
             follower_start: np.ndarray, seconds: float, tc: float = 0.01) -> np.ndarray:
    """True-state control (no estimator, no noise): (T, 2) errors (rho - rho_d, phi - phi_d)."""
    leader = np.array([0.0, 0.0, 0.3])
    follower = follower_start.copy()
    errors = []
    for _ in range(int(seconds / tc)):
        s = relative_state(leader, follower)
        errors.append((s[0] - desired[0], wrap(s[1] - desired[1])))
        v, w = formation_command(s, leader_input, desired, (k1, k2), 10.0, 10.0, 0.1)
        leader = step_pose(leader, *leader_input, tc)
        follower = step_pose(follower, v, w, tc)
    return np.array(errors)


@pytest.mark.parametrize("leader_input", [(0.5, 0.0), (0.6, 0.15)])
def test_errors_decay_exponentially_at_the_gains(leader_input):
    """Eq. 23: rho error ~ exp(-k1 t), bearing error ~ exp(-k2 t)."""
    k1, k2, tc = 0.15, 0.25, 0.01
    desired = (0.9, -np.pi / 4)  # 7pi/4: leader 45 degrees front-left
    start = np.array([-1.2, -0.9, 0.5])  # behind and right of the leader, not in formation
    err = simulate(k1, k2, leader_input, desired, start, seconds=20.0, tc=tc)
    t = np.arange(len(err)) * tc
    for column, gain in ((0, k1), (1, k2)):
        e = np.abs(err[:, column])
        assert e[0] > 0.05  # a real initial error
        window = (t > 2.0) & (t < 15.0)
        rate = -np.polyfit(t[window], np.log(e[window]), 1)[0]
        assert rate == pytest.approx(gain, rel=0.03)
        # and the error at 15 s is what exp(-k t) predicts from 2 s, within 5 %
        i2, i15 = int(2.0 / tc), int(15.0 / tc)
        assert e[i15] / e[i2] == pytest.approx(math.exp(-gain * 13.0), rel=0.05)


def test_commands_are_bounded_near_the_singularity():
    # Leader abeam (phi = 0, sin(phi) = 0): B(s) is singular; the command stays finite.
    for phi in (0.0, 1e-9, -1e-9, np.pi, np.pi - 1e-12):
        v, w = formation_command((1.0, phi, 0.0), (1.0, 0.0), (0.9, -np.pi / 2), (0.15, 0.25), 2.0, 3.0, 0.1)
        assert abs(v) <= 2.0 and abs(w) <= 3.0
        assert np.isfinite(v) and np.isfinite(w)


def test_in_formation_the_follower_copies_the_leader():
    # Exactly in formation with equal headings: the command reproduces the leader's speed.
    v, w = formation_command((0.9, -np.pi / 2, 0.0), (0.7, 0.0), (0.9, -np.pi / 2), (0.15, 0.25), 2.0, 3.0, 0.1)
    assert v == pytest.approx(0.7)
    assert w == pytest.approx(0.0, abs=1e-12)
