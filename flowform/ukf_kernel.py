"""The batched UKF's step (batched_estimator.py) compiled: one filter after another, in plain
loops over its 7 sigma points and 3 x 3 matrices, compiled by numba.

Why compiled: at 100 followers the vectorised numpy step spent most of its time in the 150 or
so numpy calls of a step (a few microseconds each, whatever the batch size), not in
arithmetic.  In loops every follower's step is a fixed sequence of scalar operations, so its
result depends on its own inputs only (not on the batch it is in), and every sum over sigma
points adds them in order i = 0..6.  Transcendentals are the C library's (``math.sin``,
``math.atan2``), the same on every machine with the same libm, where numpy's SIMD loops may
differ by the CPU they run on.

The names follow batched_estimator.py's docstring, which states the filter's equations.
Compiled on first use with compiled.py's settings.
"""

from __future__ import annotations

import math

import numpy as np

from flowform import fpmath as fm
from flowform.compiled import helper, kernel, maximum, wrap
from flowform.estimator import RHO_MIN
from flowform.kinematics import relative_rates_of

fm.load()  # fpmath's names compile to its scalar forms in the kernels below

#: estimator.process_model's rates (kinematics.relative_rates_of, compiled: the one law).
_rates = helper(relative_rates_of)


@helper
def _lower_factor(P: np.ndarray, scale: float, out: np.ndarray) -> bool:
    """L with L L^T = a = scale P for a symmetric positive-definite 3 x 3 ``a``, into the lower
    triangle of ``out`` (3, 3), the rest zeroed: the closed form, row by row.  False (``out``
    then undefined) if ``a`` is not positive definite: a pivot <= 0 or not a number, each
    checked before its square root (NaN compares False)."""
    a00 = scale * P[0, 0]
    if not a00 > 0.0:
        return False
    l00 = math.sqrt(a00)
    l10, l20 = scale * P[1, 0] / l00, scale * P[2, 0] / l00
    d1 = scale * P[1, 1] - l10 * l10
    if not d1 > 0.0:
        return False
    l11 = math.sqrt(d1)
    l21 = (scale * P[2, 1] - l20 * l10) / l11
    d2 = scale * P[2, 2] - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        return False
    out[0, 0], out[1, 0], out[2, 0], out[1, 1], out[2, 1], out[2, 2] = l00, l10, l20, l11, l21, math.sqrt(d2)
    out[0, 1] = out[0, 2] = out[1, 2] = 0.0
    return True


@helper
def _sigma_points(x: np.ndarray, P: np.ndarray, scale: float, L: np.ndarray, chi: np.ndarray) -> bool:
    """The 7 points x, x + U_k, x - U_k (k = 0..2) of x (3,), P (3, 3) into ``chi`` (7, 3),
    with U = chol((lambda + n) P)^T (row k of U is column k of L), the angles of the six
    outer points wrapped.  False if (lambda + n) P is not positive definite."""
    if not _lower_factor(P, scale, L):
        return False
    for d in range(3):
        chi[0, d] = x[d]
    for k in range(3):
        for d in range(3):
            chi[1 + k, d] = x[d] + L[d, k]
            chi[4 + k, d] = x[d] - L[d, k]
    for i in range(1, 7):
        chi[i, 1], chi[i, 2] = wrap(chi[i, 1]), wrap(chi[i, 2])
    return True


@helper
def _circular_mean(w: np.ndarray, points: np.ndarray, d: int) -> float:
    """The weighted circular mean of column d of ``points`` (estimator.mean_x / mean_z)."""
    s, c = fm.sin(points[0, d]) * w[0], fm.cos(points[0, d]) * w[0]
    for i in range(1, 7):
        s += fm.sin(points[i, d]) * w[i]
        c += fm.cos(points[i, d]) * w[i]
    return fm.arctan2(s, c)


@helper
def _weighted_outer(w: np.ndarray, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = sum_i w_i a_i b_i^T over the 7 points, added in order i = 0, 1, ..."""
    for m in range(a.shape[1]):
        for n in range(b.shape[1]):
            acc = a[0, m] * w[0] * b[0, n]
            for i in range(1, 7):
                acc += a[i, m] * w[i] * b[i, n]
            out[m, n] = acc


@kernel
def advance_all(x: np.ndarray, P: np.ndarray, u_l: np.ndarray, u_f: np.ndarray, y: np.ndarray,
                 Wm: np.ndarray, Wc: np.ndarray, scale: float, tc: float, Q: np.ndarray, R: np.ndarray,
                 out_x: np.ndarray, out_P: np.ndarray) -> int:
    """The kernel of BatchedEstimator.advance, one filter after another: out_x (M, 3) and
    out_P (M, 3, 3) from x, P, the inputs and the measurements.  A filter whose covariance
    stops being positive definite comes out NaN (its caller raises); returns how many did."""
    chi, r, e, L = np.empty((7, 3)), np.empty((7, 3)), np.empty((7, 2)), np.empty((3, 3))
    xm, Pm, Pxz, S, SI, K, SK = (np.empty(3), np.empty((3, 3)), np.empty((3, 2)), np.empty((2, 2)),
                                 np.empty((2, 2)), np.empty((3, 2)), np.empty((2, 3)))
    failed = 0
    for f in range(x.shape[0]):
        # predict: chi' = chi + tc f(chi) with rho >= RHO_MIN in f (estimator.process_model)
        if not _sigma_points(x[f], P[f], scale, L, chi):
            out_x[f], out_P[f] = np.nan, np.nan
            failed += 1
            continue
        v_l, w_l, v_f, w_f = u_l[f, 0], u_l[f, 1], u_f[f, 0], u_f[f, 1]
        for i in range(7):
            rho = maximum(chi[i, 0], RHO_MIN)
            d_rho, d_phi, d_alpha = _rates(rho, chi[i, 1], chi[i, 2], (v_l, w_l), (v_f, w_f))
            chi[i, 0] += tc * d_rho
            chi[i, 1] += tc * d_phi
            chi[i, 2] += tc * d_alpha
        acc = chi[0, 0] * Wm[0]
        for i in range(1, 7):
            acc += chi[i, 0] * Wm[i]
        xm[0], xm[1], xm[2] = acc, _circular_mean(Wm, chi, 1), _circular_mean(Wm, chi, 2)
        for i in range(7):
            r[i, 0], r[i, 1], r[i, 2] = chi[i, 0] - xm[0], wrap(chi[i, 1] - xm[1]), wrap(chi[i, 2] - xm[2])
        _weighted_outer(Wc, r, r, L)
        for i in range(3):
            for j in range(3):
                Pm[i, j] = 0.5 * (L[i, j] + L[j, i]) + Q[i, j]
        # update, from points drawn again around the prior (filterpy's order)
        if not _sigma_points(xm, Pm, scale, L, chi):
            out_x[f], out_P[f] = np.nan, np.nan
            failed += 1
            continue
        for i in range(7):
            r[i, 0], r[i, 1], r[i, 2] = chi[i, 0] - xm[0], wrap(chi[i, 1] - xm[1]), wrap(chi[i, 2] - xm[2])
        z0, z1 = _circular_mean(Wm, chi, 1), _circular_mean(Wm, chi, 2)
        for i in range(7):
            e[i, 0], e[i, 1] = wrap(chi[i, 1] - z0), wrap(chi[i, 2] - z1)
        _weighted_outer(Wc, e, e, SI)
        for i in range(2):
            for j in range(2):
                S[i, j] = 0.5 * (SI[i, j] + SI[j, i]) + R[i, j]
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        SI[0, 0], SI[1, 1], SI[0, 1], SI[1, 0] = S[1, 1] / det, S[0, 0] / det, -S[0, 1] / det, -S[1, 0] / det
        _weighted_outer(Wc, r, e, Pxz)
        for i in range(3):
            for j in range(2):
                K[i, j] = Pxz[i, 0] * SI[0, j] + Pxz[i, 1] * SI[1, j]
        for i in range(2):
            for j in range(3):
                SK[i, j] = S[i, 0] * K[j, 0] + S[i, 1] * K[j, 1]
        i0, i1 = wrap(y[f, 0] - z0), wrap(y[f, 1] - z1)
        for i in range(3):
            out_x[f, i] = xm[i] + K[i, 0] * i0 + K[i, 1] * i1
            for j in range(3):
                out_P[f, i, j] = Pm[i, j] - (K[i, 0] * SK[0, j] + K[i, 1] * SK[1, j])
        out_x[f, 1], out_x[f, 2] = wrap(out_x[f, 1]), wrap(out_x[f, 2])
        out_x[f, 0] = maximum(out_x[f, 0], RHO_MIN)
    return failed


@kernel
def cholesky_all(m: np.ndarray, out: np.ndarray) -> int:
    """_lower_factor of each (3, 3) of m (K, 3, 3) into out; returns how many failed."""
    failed = 0
    for k in range(m.shape[0]):
        if not _lower_factor(m[k], 1.0, out[k]):
            failed += 1
    return failed
