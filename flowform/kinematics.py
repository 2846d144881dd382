"""Unicycle kinematics and the leader-follower relative state (paper Eq. 15-16, 19).

Unicycle (every robot):  x' = v cos(theta),  y' = v sin(theta),  theta' = omega,
integrated with the forward Euler step of the tick ``tc`` (paper Eq. 19) by :func:`step_pose`.

Relative state of follower F to its leader L, s = (rho, phi, alpha) (conventions.py):
``phi`` is measured counter-clockwise from F's local +y axis and ``alpha = theta_L - theta_F``.

Derivation from world-frame geometry.  Let d = p_L - p_F = rho (cos lam, sin lam) with the
line-of-sight angle lam = theta_F + pi/2 + phi.  Then

    rho'  = (p_L' - p_F') . (cos lam, sin lam)
          = v_L cos(theta_L - lam) - v_F cos(theta_F - lam)
    lam'  = (p_L' - p_F') . (-sin lam, cos lam) / rho
          = (v_L sin(theta_L - lam) - v_F sin(theta_F - lam)) / rho

With theta_L - lam = alpha - phi - pi/2, theta_F - lam = -phi - pi/2 and delta := phi - alpha:

    rho'   = v_F sin(phi) - v_L sin(delta)
    phi'   = (v_F cos(phi) - v_L cos(delta)) / rho - omega_F          (phi' = lam' - omega_F)
    alpha' = omega_L - omega_F

The paper's Eq. 15 writes these rows with the sines and cosines of a bearing measured from the
heading, and mixes alpha = theta_F - theta_L (rows 1-2) with alpha = theta_L - theta_F
(row 3); the rows above are self-consistent and are checked against finite differences of
integrated world poses in the tests.

In the form of Eq. 20, with outputs s_r = (rho, phi) and inputs U = (v, omega):

    s_r' = A(s) U_L + B(s) U_F,   A = [[-sin d, 0], [-cos d / rho, 0]],
                                  B = [[sin phi, 0], [cos phi / rho, -1]]

and det B = -sin(phi): B is singular when the leader is abeam (phi = 0 or pi).
"""

from __future__ import annotations

import numpy as np

from flowform.conventions import BEARING_REFERENCE, wrap


def step_pose(pose: np.ndarray, v: float, omega: float, tc: float) -> np.ndarray:
    """One forward-Euler step of the unicycle (paper Eq. 19); heading wrapped."""
    x, y, theta = pose
    return np.array([x + tc * v * np.cos(theta), y + tc * v * np.sin(theta), wrap(theta + tc * omega)])


def relative_state(leader_pose: np.ndarray, follower_pose: np.ndarray) -> tuple[float, float, float]:
    """(rho, phi, alpha) of the leader as seen from the follower (conventions.py)."""
    xl, yl, thl = leader_pose
    xf, yf, thf = follower_pose
    dx, dy = xl - xf, yl - yf
    rho = float(np.hypot(dx, dy))
    phi = wrap(np.arctan2(dy, dx) - thf - BEARING_REFERENCE)
    return rho, float(phi), float(wrap(thl - thf))


def relative_rates(state: np.ndarray, leader_input: np.ndarray,
                   follower_input: np.ndarray) -> tuple[float, float, float]:
    """(rho', phi', alpha') of the relative state under the two robots' (v, omega)."""
    rho, phi, alpha = state
    v_l, w_l = leader_input
    v_f, w_f = follower_input
    delta = phi - alpha
    return (
        float(v_f * np.sin(phi) - v_l * np.sin(delta)),
        float((v_f * np.cos(phi) - v_l * np.cos(delta)) / rho - w_f),
        float(w_l - w_f),
    )


def relative_rates_batch(states: np.ndarray, leader_input: np.ndarray,
                         follower_input: np.ndarray) -> np.ndarray:
    """:func:`relative_rates` for (K, 3) states at once (the UKF's sigma points)."""
    rho, phi, alpha = states[:, 0], states[:, 1], states[:, 2]
    v_l, w_l = leader_input
    v_f, w_f = follower_input
    delta = phi - alpha
    out = np.empty_like(states)
    out[:, 0] = v_f * np.sin(phi) - v_l * np.sin(delta)
    out[:, 1] = (v_f * np.cos(phi) - v_l * np.cos(delta)) / rho - w_f
    out[:, 2] = w_l - w_f
    return out


def line_of_sight_rate(state: np.ndarray, leader_input: np.ndarray, follower_input: np.ndarray) -> float:
    """|lam'| = |v_F cos(phi) - v_L cos(delta)| / rho, rad/s: how fast the line of sight turns
    in the world frame.  Bearings carry information about rho only through this term (rho
    enters phi' only in it), so where it is ~0 the distance is unobservable.
    """
    rho, phi, alpha = state
    v_l, _ = leader_input
    v_f, _ = follower_input
    return float(abs(v_f * np.cos(phi) - v_l * np.cos(phi - alpha)) / rho)


def control_matrices(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A(s), B(s) of Eq. 20 for s_r = (rho, phi) (see the module docstring)."""
    rho, phi, alpha = state
    delta = phi - alpha
    a = np.array([[-np.sin(delta), 0.0], [-np.cos(delta) / rho, 0.0]])
    b = np.array([[np.sin(phi), 0.0], [np.cos(phi) / rho, -1.0]])
    return a, b
