"""Least-squares circle and arc fits of obstacle outlines (paper section 2.2, Eq. 12-14).

The paper fits a circle ``(x - a)^2 + (y - b)^2 = r^2`` to outline points by minimising the sum
of squared *geometric* distances

    E(a, b, r) = sum_i (sqrt((x_i - a)^2 + (y_i - b)^2) - r)^2             (Eq. 12-14)

We start from the algebraic (Kasa) fit, which is linear in (a, b, c = r^2 - a^2 - b^2), and
refine E with Levenberg-Marquardt.  Points are centred and scaled first, so the fit is
invariant to where the obstacle sits and how large it is.

Nearly collinear points have no finite best circle: the fitted radius grows without bound.
Both fits raise :class:`FitError` for them (and for too few or coincident points) instead of
dividing by zero; callers that model straight walls catch it (see ``obstacles/circle_fit.py``).
"""

from __future__ import annotations

import numpy as np

from flowform import fpmath, linalg
from flowform.conventions import wrap

#: A fitted radius larger than this many times the points' extent counts as "no circle".
MAX_RADIUS_OVER_EXTENT = 1.0e3


class FitError(ValueError):
    """The points do not define a circle (too few, coincident, or collinear)."""


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise FitError(f"points must have shape (K, 2), got {pts.shape}")
    if len(pts) < 3:
        raise FitError(f"need at least 3 points to fit a circle, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise FitError("points contain NaN or infinity")
    return pts


def _geometric_fit(pts: np.ndarray) -> tuple[np.ndarray, float]:
    mean = pts.mean(axis=0)
    extent = float(np.max(np.linalg.norm(pts - mean, axis=1)))
    if extent == 0.0:
        raise FitError("all points coincide")
    q = (pts - mean) / extent  # centred, unit extent

    # Algebraic start: x^2 + y^2 = 2 a x + 2 b y + c, linear least squares.
    # (singular values and least squares from a Householder QR in a fixed order: flowform.linalg)
    design = np.column_stack([2.0 * q, np.ones(len(q))])
    sing = linalg.singular_values(design)
    if sing[-1] < 1e-9 * sing[0]:
        raise FitError("points are collinear: no circle fits them")
    a, b, c = linalg.lstsq(design, np.sum(q * q, axis=1))
    params = np.array([a, b, np.sqrt(max(c + a * a + b * b, 1e-300))])

    # Levenberg-Marquardt on the geometric distances (Eq. 12-14).
    def residuals(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = q - p[:2]
        dist = fpmath.hypot(d[:, 0], d[:, 1])
        dist = np.where(dist == 0.0, 1e-300, dist)
        jac = np.column_stack([-d / dist[:, None], -np.ones(len(q))])
        return dist - p[2], jac

    lam = 1e-3
    res, jac = residuals(params)
    cost = linalg.dot(res, res)
    for _ in range(100):
        jtj = linalg.matmul(jac.T, jac)
        step = linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -linalg.matvec(jac.T, res))
        trial = params + step
        trial_res, trial_jac = residuals(trial)
        trial_cost = linalg.dot(trial_res, trial_res)
        if trial_cost <= cost:
            converged = cost - trial_cost <= 1e-15 * max(cost, 1e-30) or np.max(np.abs(step)) < 1e-13
            params, res, jac, cost = trial, trial_res, trial_jac, trial_cost
            lam = max(lam / 10.0, 1e-12)
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break

    radius = abs(params[2])
    if radius > MAX_RADIUS_OVER_EXTENT:
        raise FitError(
            f"points are nearly collinear: best circle radius {radius * extent:.3g} is "
            f"{radius:.0f}x their extent"
        )
    return mean + extent * params[:2], float(extent * radius)


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle through a closed outline.

    Args:
        points: (K, 2) outline points, K >= 3.

    Returns:
        ``(center, radius)``: center as a (2,) array, radius in metres.

    Raises:
        FitError: too few, non-finite, coincident or (nearly) collinear points.
    """
    return _geometric_fit(_as_points(points))


def fit_arc(points: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """Least-squares arc through an open outline, traversed in the order of the points.

    The circle is the same geometric fit as :func:`fit_circle`.  ``start_angle`` is the polar
    angle (about ``center``) of the first point; ``end_angle`` is reached by following the
    points in order, so ``end_angle > start_angle`` for a counter-clockwise arc and
    ``end_angle < start_angle`` for a clockwise one; ``|end - start|`` may exceed pi.

    Returns:
        ``(center, radius, start_angle, end_angle)``, angles in radians.
    """
    pts = _as_points(points)
    center, radius = _geometric_fit(pts)
    polar = fpmath.arctan2(pts[:, 1] - center[1], pts[:, 0] - center[0])
    steps = wrap(np.diff(polar))
    start = float(polar[0])
    return center, radius, start, start + float(np.sum(steps))
