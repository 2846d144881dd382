"""Dense linear algebra that gives the same bits on every machine: the one place the core's
LU solves, condition numbers, least squares and principal axes come from.

Why our own: numpy's and scipy's ``solve``, ``lu_factor``, ``cond``, ``lstsq``, ``svd`` and
even ``@`` call the BLAS / LAPACK numpy was built with (OpenBLAS), which picks its kernels by
CPU: the same matrix factorised on an AVX-512 and on an AVX2 machine differs in the last bits
(other blockings, other summation orders, fused multiply-adds).  A recording made where one
runs would not replay where the other does.

Here every result is a fixed sequence of IEEE-754 + - * / and sqrt, each correctly rounded:
numba compiles without fast-math (no reassociation, no fused multiply-add: compiled.py), so
the compiler may vectorise a loop over independent elements but never reorders a sum.  Where a
loop is tiled for speed (the LU's trailing update) each element still receives its terms in
the same order as in the plain textbook loop, so the tiling does not show in the bits.

Conventions (0-based, scipy's): ``lu_factor(a)`` returns ``(lu, piv)`` with P A = L U, L unit
lower triangular below the diagonal of ``lu``, U upper triangular on and above it, and row k
swapped with row ``piv[k]`` at step k (LAPACK dgetrf's meaning).  An exactly zero pivot or a
non-finite entry raises :class:`numpy.linalg.LinAlgError` (as numpy's solve does for a
singular matrix: callers catch it).

The loops are compiled (linalg_kernels.py, loaded on the first call, so that importing the core
loads no numba); each states there the order of its operations.  Speed on this 2-core machine
(one core): LU of 500 / 1000 / 2000 in about 0.007 / 0.065 / 0.36 s (OpenBLAS on two cores:
0.004 / 0.021 / 0.10 s), a solve with the factors of 2000 in 3 ms.
"""

from __future__ import annotations

import math
from types import ModuleType

import numpy as np

from flowform import fpmath

#: Up to this order condition_1 is exact (from A^-1), above it Higham's estimate.
EXACT_CONDITION_ORDER = 256
#: Iterations of Hager / Higham's estimator (LAPACK dlacn2's ITMAX).
ESTIMATOR_ITERATIONS = 5

_kernels: ModuleType | None = None


def _k() -> ModuleType:
    """The compiled loops (linalg_kernels), loaded on the first call: importing this module
    loads no numba."""
    global _kernels
    if _kernels is None:
        from flowform import linalg_kernels

        _kernels = linalg_kernels
    return _kernels


# ---------------------------------------------------------------------------------------------
# LU with partial pivoting


def lu_factor(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LU factorisation with partial pivoting, P A = L U (module docstring for the layout).

    The arithmetic is that of the textbook right-looking loop: for k = 0 .. n-1, the first row
    p >= k of largest |a_pk| is swapped with row k (whole rows), l_ik = a_ik / a_kk for i > k
    (a division, not a product with 1 / a_kk), and a_ij <- a_ij - l_ik a_kj for i, j > k (a
    rounded product, then a rounded difference).  It runs blocked as LAPACK dgetrf does: 64
    columns factorised at a time, their updates to the rest of the matrix delayed and applied
    in one cache-tiled pass; that changes when an element receives its updates, never their
    order (increasing k), so the bits are those of the plain loop for any blocking.

    Args:
        a: (n, n) matrix (not changed).

    Returns:
        ``(lu, piv)``: the (n, n) factors and the (n,) int64 row interchanges.

    Raises:
        numpy.linalg.LinAlgError: ``a`` has a NaN or an infinity, or an exactly zero pivot
            (the matrix is singular).
    """
    lu = np.array(a, dtype=np.float64, order="C", copy=True)
    if lu.ndim != 2 or lu.shape[0] != lu.shape[1]:
        raise np.linalg.LinAlgError(f"need a square matrix, got shape {lu.shape}")
    if not np.all(np.isfinite(lu)):
        raise np.linalg.LinAlgError("matrix has NaN or infinite entries")
    piv = np.zeros(len(lu), dtype=np.int64)
    if len(lu) and _k().lu_in_place(lu, piv):
        raise np.linalg.LinAlgError("Singular matrix")
    return lu, piv


# ---------------------------------------------------------------------------------------------
# Triangular solves


def lu_solve(factors: tuple[np.ndarray, np.ndarray], b: np.ndarray) -> np.ndarray:
    """x with A x = b from ``lu_factor(A)``: x = U^-1 L^-1 P b (module docstring).

    P b: the interchanges in order k = 0 .. n-1.  L^-1: y_i = b_i - l_i0 y_0 - ... - l_i,i-1
    y_i-1, the subtractions in this order.  U^-1: for i = n-1 down to 0, x_i = (y_i - u_i,n-1
    x_n-1 - ... - u_i,i+1 x_i+1) / u_ii, the subtractions in this order (decreasing column).

    Args:
        factors: ``(lu, piv)`` from :func:`lu_factor`.
        b: (n,) right-hand side, or (n, m) of m right-hand sides in columns (each column gives
            the bits it gives alone).

    Returns:
        x, of b's shape.
    """
    lu, piv = factors
    x = np.array(b, dtype=np.float64, order="C", copy=True)
    if x.shape[:1] != lu.shape[:1] or x.ndim not in (1, 2):
        raise ValueError(f"right-hand side of shape {x.shape} for a {lu.shape} system")
    if len(x):
        if x.ndim == 1:
            _k().solve_vector(lu, piv, x)
        else:
            _k().solve_columns(lu, piv, x)
    return x


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b (LU with partial pivoting); b (n,) or (n, m).  Raises
    numpy.linalg.LinAlgError for a singular or non-finite A (:func:`lu_factor`)."""
    return lu_solve(lu_factor(a), b)


# ---------------------------------------------------------------------------------------------
# Condition number


def condition_1(a: np.ndarray, lu: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """The 1-norm condition number kappa_1(A) = ||A||_1 ||A^-1||_1, ||B||_1 = max_j sum_i |b_ij|.

    ||A||_1 sums each column in increasing row order.  ||A^-1||_1 is exact for n <=
    EXACT_CONDITION_ORDER (A^-1 by :func:`lu_solve` of the identity: n^3 more flops); above,
    Hager's estimate with Higham's refinements, step for step LAPACK dlacn2 as dgecon calls it
    (ITMAX = ESTIMATOR_ITERATIONS; products with B = U^-1 L^-1, whose 1-norm is ||A^-1||_1
    since P only permutes columns, and B^T = L^-T U^-T, each O(n^2) from the factors): it
    maximises ||B x||_1 over the vertices of the unit 1-ball, x = e / n first, then x = e_j for
    j the first largest |(B^T sign(B x))_j|, until the sign vector repeats or the estimate
    stops growing (keeping the larger of the last two, where dlacn2 keeps the last), and last
    x_i = (-1)^i (1 + i / (n - 1)), whose 2 ||B x||_1 / (3 n) guards against matrices that
    mislead the ascent (Higham 1988, ACM TOMS 14, 381-396).  The estimate is a lower bound of
    ||A^-1||_1, in practice exact or within a factor 3.  kappa_1 / n <= kappa_2 <= n kappa_1.

    Args:
        a: (n, n) matrix.
        lu: its ``lu_factor`` if already known.

    Returns:
        kappa_1 >= 1; 1.0 for an empty matrix; infinity for a singular (exactly zero pivot) or
        non-finite one.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    n = len(a)
    if n == 0:
        return 1.0
    if lu is None:
        try:
            lu = lu_factor(a)
        except np.linalg.LinAlgError:
            return math.inf
    if n <= EXACT_CONDITION_ORDER:
        inverse_norm = _k().norm_1(lu_solve(lu, np.eye(n)))
    else:
        inverse_norm = _k().inverse_norm_estimate(lu[0], ESTIMATOR_ITERATIONS)
    kappa = float(_k().norm_1(a)) * float(inverse_norm)
    return kappa if kappa == kappa else math.inf


# ---------------------------------------------------------------------------------------------
# Small products in a fixed order


def dot(x: np.ndarray, y: np.ndarray) -> float:
    """sum_i x_i y_i, summed in increasing i (no BLAS)."""
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    if len(x) != len(y):
        raise ValueError(f"dot of lengths {len(x)} and {len(y)}")
    return float(_k().dot(x, y))


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A B for (m, p) A and (p, n) or (p,) B, each entry sum_k a_ik b_kj in increasing k (no
    BLAS; meant for small matrices: no blocking)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    vector = b.ndim == 1
    b2 = b.reshape(-1, 1) if vector else b
    if a.ndim != 2 or a.shape[1] != b2.shape[0]:
        raise ValueError(f"matmul of shapes {a.shape} and {b.shape}")
    out = np.empty((a.shape[0], b2.shape[1]))
    _k().matmul(a, b2, out)
    return out[:, 0] if vector else out


def matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x for an (m, n) A: each entry sum_k a_ik x_k in increasing k."""
    return matmul(a, np.asarray(x, dtype=np.float64).reshape(-1))


# ---------------------------------------------------------------------------------------------
# Least squares (Householder QR) and small SVDs


def qr_r(a: np.ndarray) -> np.ndarray:
    """The (k, k) upper triangular R of A = Q R for an (m, k) A, m >= k, by k Householder
    reflections H_j = I - 2 v v^T / (v^T v) of rows j .. m-1: for column j, s = sum_{i >= j}
    a_ij^2 (increasing i), alpha = -sign(a_jj) sqrt(s) (sign(0) = +), v = (a_jj - alpha,
    a_j+1,j, ..., a_m-1,j), and every later column c becomes c - (2 (v . c) / (v . v)) v (dot
    products in increasing i); R_jj = alpha.  A and R have the same singular values."""
    r = np.array(a, dtype=np.float64, order="C", copy=True)
    if r.ndim != 2 or r.shape[0] < r.shape[1]:
        raise ValueError(f"need an (m, k) matrix with m >= k, got {r.shape}")
    _k().householder(r, np.zeros(len(r)))
    return r[: r.shape[1]].copy()


def lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The x minimising ||A x - b||_2 for an (m, k) A of full column rank, m >= k: x = R^-1 (Q^T
    b)[:k] from the Householder QR (:func:`qr_r`), R^-1 by back substitution (as in
    :func:`lu_solve`).  Meant for small k (circle fits: k = 3).

    Raises:
        numpy.linalg.LinAlgError: A is rank deficient (an exactly zero diagonal in R) or not
            finite.  For a nearly rank-deficient A test :func:`singular_values` first.
    """
    r = np.array(a, dtype=np.float64, order="C", copy=True)
    y = np.array(b, dtype=np.float64, order="C", copy=True).reshape(-1)
    if r.ndim != 2 or r.shape[0] < r.shape[1] or len(y) != len(r):
        raise ValueError(f"least squares of shapes {np.shape(a)} and {np.shape(b)}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(y))):
        raise np.linalg.LinAlgError("least squares of NaN or infinite entries")
    _k().householder(r, y)
    k = r.shape[1]
    if np.any(np.diag(r[:k]) == 0.0):
        raise np.linalg.LinAlgError("rank-deficient least squares")
    x = y[:k].copy()
    _k().back_substitute(np.ascontiguousarray(r[:k]), x)
    return x


def singular_values(a: np.ndarray) -> np.ndarray:
    """Singular values, in decreasing order, of an (m, k) matrix with m >= k and small k: those
    of its R factor (:func:`qr_r`; equal to A's to rounding: ||A|| 2^-52 or so, so a ratio
    s_min / s_max below 1e-9 tells a rank-deficient, e.g. collinear, design robustly) by
    one-sided Jacobi.  Replaces ``numpy.linalg.svd(a, compute_uv=False)``."""
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise np.linalg.LinAlgError("singular values of NaN or infinite entries")
    r = qr_r(a)
    out = np.empty(len(r))
    if len(r):
        _k().jacobi_singular_values(r, out)
    return out


# ---------------------------------------------------------------------------------------------
# Principal axis of a planar point set


def principal_axis(points: np.ndarray) -> np.ndarray:
    """The unit direction of largest spread of (m, 2) points: the eigenvector of the largest
    eigenvalue of their scatter matrix [[sxx, sxy], [sxy, syy]] (sums over the points of the
    products of their offsets from the mean), at the angle theta = atan2(2 sxy, sxx - syy) / 2
    (fpmath).  Replaces the first right singular vector of ``numpy.linalg.svd(points - mean)``.

    Sign: the axis points from the first point towards the last (axis . (p_last - p_first) >= 0,
    as LAPACK's SVD happened to give for ordered points on a line); when that is 0, theta is
    taken in (-pi/2, pi/2] (x component > 0, or the axis (0, 1)).  An axis-aligned scatter
    (sxy = 0) gives exactly (+-1, 0) or (0, +-1); coincident points give (1, 0)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or not len(pts):
        raise ValueError(f"need (m, 2) points, got shape {pts.shape}")
    d = pts - pts.mean(axis=0)
    dx, dy = d[:, 0], d[:, 1]
    sxx, syy, sxy = float(np.sum(dx * dx)), float(np.sum(dy * dy)), float(np.sum(dx * dy))
    if sxy == 0.0:
        axis = np.array([1.0, 0.0]) if sxx >= syy else np.array([0.0, 1.0])
    else:
        theta = 0.5 * fpmath.arctan2(2.0 * sxy, sxx - syy)  # in (-pi/2, pi/2): sxy != 0
        axis = np.array([fpmath.cos(theta), fpmath.sin(theta)])
    run = pts[-1] - pts[0]
    if axis[0] * run[0] + axis[1] * run[1] < 0.0:
        axis = -axis
    return axis
