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

from flowform import fpmath as fm
from flowform.conventions import BEARING_REFERENCE, wrap


def step_pose(pose: np.ndarray, v: float, omega: float, tc: float) -> np.ndarray:
    """One forward-Euler step of the unicycle (paper Eq. 19); heading wrapped."""
    return step_poses(pose, v, omega, tc)


def step_poses(poses: np.ndarray, v: np.ndarray | float, omega: np.ndarray | float, tc: float) -> np.ndarray:
    """:func:`step_pose` of (..., 3) poses under commands of their shape (...,), element-wise:
    the world integrates every robot of a tick with it, replay every tick of a run at once."""
    p = np.asarray(poses, dtype=float)
    x, y, theta = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([x + tc * v * fm.cos(theta), y + tc * v * fm.sin(theta), wrap(theta + tc * omega)], axis=-1)


def relative_state(leader_pose: np.ndarray, follower_pose: np.ndarray) -> tuple:
    """(rho, phi, alpha) of the leader as seen from the follower (conventions.py).

    Poses are (3,) arrays, giving three floats, or (..., 3) arrays, giving three arrays."""
    lead, foll = np.asarray(leader_pose, dtype=float), np.asarray(follower_pose, dtype=float)
    dx, dy = lead[..., 0] - foll[..., 0], lead[..., 1] - foll[..., 1]
    rho = fm.hypot(dx, dy)
    phi = wrap(fm.arctan2(dy, dx) - foll[..., 2] - BEARING_REFERENCE)
    alpha = wrap(lead[..., 2] - foll[..., 2])
    if lead.ndim == 1 and foll.ndim == 1:
        return float(rho), float(phi), float(alpha)
    return rho, np.asarray(phi, dtype=float), np.asarray(alpha, dtype=float)


def relative_rates(states: np.ndarray, leader_input: tuple[float, float],
                   follower_input: tuple[float, float]) -> np.ndarray:
    """(rho', phi', alpha') of (3,) or (K, 3) relative states under the two robots' (v, omega),
    with the same shape as ``states`` (K sigma points at once in the filter)."""
    s = np.asarray(states, dtype=float)
    out = np.empty_like(s)
    out[..., 0], out[..., 1], out[..., 2] = relative_rates_of(s[..., 0], s[..., 1], s[..., 2], leader_input,
                                                              follower_input)
    return out


def relative_rates_of(rho: np.ndarray, phi: np.ndarray, alpha: np.ndarray, leader_input: tuple,
                      follower_input: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`relative_rates` on the components (rho, phi, alpha) as separate arrays (and the
    inputs' v, omega broadcasting with them): the batched filter's layout.  alpha' has the
    inputs' shape, not the states'.

        rho'   = v_F sin(phi) - v_L sin(phi - alpha)
        phi'   = (v_F cos(phi) - v_L cos(phi - alpha)) / rho - omega_F
        alpha' = omega_L - omega_F
    """
    v_l, w_l = leader_input
    v_f, w_f = follower_input
    delta = phi - alpha
    return v_f * fm.sin(phi) - v_l * fm.sin(delta), (v_f * fm.cos(phi) - v_l * fm.cos(delta)) / rho - w_f, w_l - w_f


def line_of_sight_rate(state, leader_input, follower_input):
    """|lam'| = |v_F cos(phi) - v_L cos(delta)| / rho, rad/s: how fast the line of sight turns
    in the world frame.  Bearings carry information about rho only through this term (rho
    enters phi' only in it), so where it is ~0 the distance is unobservable.  Elementwise on
    arrays (a float for floats); the omegas do not enter.
    """
    rho, phi, alpha = state
    v_l, _ = leader_input
    v_f, _ = follower_input
    rate = np.abs(v_f * fm.cos(phi) - v_l * fm.cos(phi - alpha)) / rho
    return float(rate) if np.ndim(rate) == 0 else rate


def leader_drift(state, leader_input):
    """A(s) U_L: what the leader's motion does to (rho', phi') (Eq. 20), i.e.
    (-v_L sin(delta), -v_L cos(delta) / rho); the leader's omega does not enter.  Elementwise
    on arrays."""
    rho, phi, alpha = state
    v_l = leader_input[0]
    delta = phi - alpha
    return -v_l * fm.sin(delta), -(v_l * fm.cos(delta)) / rho


def control_matrices(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A(s), B(s) of Eq. 20 for s_r = (rho, phi) (see the module docstring); A's first column
    is :func:`leader_drift` of a unit leader speed."""
    rho, phi, _ = state
    a = np.array([[*leader_drift(state, (1.0, 0.0))], [0.0, 0.0]]).T
    b = np.array([[fm.sin(phi), 0.0], [fm.cos(phi) / rho, -1.0]])
    return a, b
