"""The formation view: every robot in the leader's frame, with its slot, its leader as its
filter estimates it (and that estimate's 2-sigma ellipse) and the bearing rays.

Leader frame: origin at the leader's centre, the leader's heading pointing up (+y), x to
its right; a point p of the world is ``R(pi/2 - theta_1) (p - p_1)``.  The picture is then
still while the formation holds, and every follower's offset from its slot is what one sees.

Estimated leader position of follower i (its UKF state is rho_hat distance, phi_hat bearing,
conventions.py): ``p_i + rho_hat u(lambda)``, ``u(lambda) = (cos lambda, sin lambda)``,
``lambda = theta_i + pi/2 + phi_hat``.  Its covariance is the filter's (rho, phi) block carried
through the linearisation J = d(position)/d(rho, phi) = [u(lambda), rho_hat u'(lambda)]:
``P = J S J^T``; the ellipse is ``{c + d : d^T P^-1 d = 2^2}``, the 2-sigma contour, as the
+-2 sigma bands of the time series.

Everything here is computed for many ticks at once (arrays with a leading tick axis) and sent
as columns; the live view sends a window of ticks, the conversion the whole run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from flowform.conventions import BEARING_REFERENCE

if TYPE_CHECKING:
    from flowform.scenario import Scenario

ELLIPSE_SIGMAS = 2.0
ELLIPSE_SEGMENTS = 48
RING_SEGMENTS = 32
HEADING_LENGTH = 2.5   # robot radii
LABEL_OFFSET = np.array([1.9, -1.3])   # robot radii from the centre: below right, clear of the heading


def to_leader_frame(leader: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(K, 2) world points ``xy`` in the frame of (K, 3) leader poses (module docstring)."""
    turn = 0.5 * np.pi - leader[:, 2]
    c, s = np.cos(turn), np.sin(turn)
    d = xy - leader[:, :2]
    return np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])


def rotate_covariance(cov: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(K, 2, 2) covariances of points rotated by ``angle`` (K,): R P R^T."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)
    return rot @ cov @ np.swapaxes(rot, -1, -2)


def estimated_leader(follower: np.ndarray, rho: np.ndarray, phi: np.ndarray,
                     cov_rho_phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position (K, 2) and covariance (K, 2, 2) of the leader as follower poses (K, 3)
    estimate it from rho_hat, phi_hat and their (K, 2, 2) covariance (module docstring)."""
    lam = follower[:, 2] + BEARING_REFERENCE + phi
    u = np.column_stack([np.cos(lam), np.sin(lam)])
    du = np.column_stack([-np.sin(lam), np.cos(lam)])
    centre = follower[:, :2] + rho[:, None] * u
    jac = np.stack([u, rho[:, None] * du], axis=-1)          # columns d/d rho, d/d phi
    return centre, jac @ cov_rho_phi @ np.swapaxes(jac, -1, -2)


def ellipses(centre: np.ndarray, cov: np.ndarray, sigmas: float = ELLIPSE_SIGMAS,
             segments: int = ELLIPSE_SEGMENTS) -> np.ndarray:
    """(K, segments + 1, 2) closed contours d^T P^-1 d = sigmas^2 around (K, 2) centres."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
    axes = vecs * (sigmas * np.sqrt(np.maximum(vals, 0.0)))[:, None, :]   # columns: semi-axes
    t = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    circle = np.stack([np.cos(t), np.sin(t)])                               # (2, S+1)
    return centre[:, None, :] + np.swapaxes(axes @ circle, -1, -2)


def rings(centre: np.ndarray, radius: float, segments: int = RING_SEGMENTS) -> np.ndarray:
    """(K, segments + 1, 2) circles of ``radius`` around (K, 2) centres."""
    t = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    return centre[:, None, :] + radius * np.stack([np.cos(t), np.sin(t)], axis=-1)[None]


def nominal_bounds(scenario: Scenario) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y ranges the formation view opens on: the slots of the formation held with every
    heading equal to the leader's, in the leader frame, padded (a start far from the slots
    is seen when zoomed out; the view is for the formation up close)."""
    pts = [np.zeros(2)]
    here = np.zeros(2)
    for spec in scenario.followers:   # follower i at rho_d from i-1 along its line of sight, reversed
        lam = 0.5 * np.pi + BEARING_REFERENCE + spec.bearing
        here = here - spec.distance * np.array([np.cos(lam), np.sin(lam)])
        pts.append(here)
    allp = np.array(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = np.maximum(0.3 * (hi - lo), 1.0) + 2 * scenario.robot_radius
    return (float(lo[0] - pad[0]), float(hi[0] + pad[0])), (float(lo[1] - pad[1]), float(hi[1] + pad[1]))


def formation_columns(rr: Any, scenario: Scenario, ticks: np.ndarray, poses: dict[int, np.ndarray],
                      estimates: dict[int, dict[str, np.ndarray]]) -> dict[str, tuple[np.ndarray, Any]]:
    """path -> (ticks, columns) of the formation view at ``ticks`` (decorated ticks where the
    leader's pose is known).  ``poses[i]``: (K, 3) poses at those ticks (NaN where missing);
    ``estimates[i]``: arrays ``rho``, ``phi`` (K,), ``cov`` (K, 9), NaN where missing."""
    out: dict[str, tuple[np.ndarray, Any]] = {}
    if len(ticks) == 0:
        return out
    lead = poses[1]
    radius = scenario.robot_radius
    turn = 0.5 * np.pi - lead[:, 2]
    local = {}
    for i, pose in poses.items():
        ok = ~np.isnan(pose[:, 0])
        local[i] = to_leader_frame(lead, pose[:, :2])
        heading = pose[ok, 2] + turn[ok]
        out[f"formation/robots/{i}/disc"] = (ticks[ok], rr.Points2D.columns(positions=local[i][ok]))
        out[f"formation/robots/{i}/label"] = (ticks[ok], rr.Points2D.columns(
            positions=local[i][ok] + LABEL_OFFSET * radius))
        out[f"formation/robots/{i}/heading"] = (ticks[ok], rr.Arrows2D.columns(
            origins=local[i][ok],
            vectors=HEADING_LENGTH * radius * np.column_stack([np.cos(heading), np.sin(heading)])))
    for spec in scenario.followers:
        i = spec.index
        if i not in poses or i - 1 not in poses:
            continue
        foll = poses[i]
        ok = ~np.isnan(foll[:, 0]) & ~np.isnan(poses[i - 1][:, 0])
        lam = foll[ok, 2] + BEARING_REFERENCE + spec.bearing
        slot = local[i - 1][ok] - spec.distance * np.column_stack([
            np.cos(lam + turn[ok]), np.sin(lam + turn[ok])])
        out[f"formation/slot/{i}"] = (ticks[ok], rr.LineStrips2D.columns(strips=rings(slot, radius)))
        out[f"formation/bearing/{i}"] = (ticks[ok], rr.LineStrips2D.columns(
            strips=np.stack([local[i][ok], local[i - 1][ok]], axis=1)))
        est = estimates.get(i)
        if est is None:
            continue
        ok = ~np.isnan(foll[:, 0]) & ~np.isnan(est["rho"])
        cov = est["cov"][ok].reshape(-1, 3, 3)[:, :2, :2]
        centre, world_cov = estimated_leader(foll[ok], est["rho"][ok], est["phi"][ok], cov)
        seen = to_leader_frame(lead[ok], centre)
        out[f"formation/estimate/{i}"] = (ticks[ok], rr.Points2D.columns(positions=seen))
        out[f"formation/estimate/{i}/ellipse"] = (ticks[ok], rr.LineStrips2D.columns(
            strips=ellipses(seen, rotate_covariance(world_cov, turn[ok]))))
    return out
