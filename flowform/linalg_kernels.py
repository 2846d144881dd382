"""The compiled half of linalg.py (numba, compiled.py's settings: no fast-math, so no
reassociation and no fused multiply-add): loaded on linalg's first call, so that importing the
core loads no numba.  The math and the conventions are in linalg.py's docstrings; each
function here says the order of its operations, which is the contract: the same inputs give
the same bits on every CPU (the compiler may vectorise a loop over independent elements, never
reorder a sum)."""

from __future__ import annotations

import math

import numpy as np

from flowform.compiled import helper, kernel

#: Columns factorised together in the LU (the panel); the rest of the matrix receives their
#: updates in one pass (the trailing update).  Tuned on 2 cores; any value gives the same bits.
LU_BLOCK = 64
#: Columns of the trailing update done together (the block of U rows they read stays in cache).
LU_TILE = 512
#: Sweeps of the one-sided Jacobi SVD (a k x k matrix converges in well under 10).
JACOBI_SWEEPS = 60


# ---------------------------------------------------------------------------------------------
# LU with partial pivoting


@helper
def _trailing_update(a: np.ndarray, k0: int, k1: int, r0: int, c0: int) -> None:
    """a[i, j] -= a[i, k] a[k, j] for k = k0 .. k1-1 in this order, every i >= r0, j >= c0.

    Tiled for cache reuse: LU_TILE columns at a time (the k1 - k0 rows of U they read stay in
    cache), four rows of A sharing each load of U.  Every element still receives its k1 - k0
    terms one after the other in increasing k, each a product rounded and then a difference
    rounded, so the result is that of the plain triple loop, whatever the tiling."""
    n_rows, n_cols = a.shape
    for j0 in range(c0, n_cols, LU_TILE):
        j1 = min(j0 + LU_TILE, n_cols)
        width = j1 - j0
        i = r0
        while i + 4 <= n_rows:
            # row views: the loop over j is then one the compiler vectorises
            a0 = a[i, j0:j1]
            a1 = a[i + 1, j0:j1]
            a2 = a[i + 2, j0:j1]
            a3 = a[i + 3, j0:j1]
            for k in range(k0, k1):
                l0 = a[i, k]
                l1 = a[i + 1, k]
                l2 = a[i + 2, k]
                l3 = a[i + 3, k]
                u = a[k, j0:j1]
                for j in range(width):
                    uj = u[j]
                    a0[j] -= l0 * uj
                    a1[j] -= l1 * uj
                    a2[j] -= l2 * uj
                    a3[j] -= l3 * uj
            i += 4
        while i < n_rows:
            a0 = a[i, j0:j1]
            for k in range(k0, k1):
                l0 = a[i, k]
                u = a[k, j0:j1]
                for j in range(width):
                    a0[j] -= l0 * u[j]
            i += 1


@kernel
def lu_in_place(a: np.ndarray, piv: np.ndarray) -> int:
    """In-place LU of the square ``a`` with partial pivoting (module docstring); returns 0, or
    k + 1 if the pivot of step k is exactly zero (``a`` is then left half done).

    The arithmetic is that of the right-looking (k, j, i) loop: at step k, the first row p >= k
    of largest |a[p, k]| is swapped with row k, l_i = a[i, k] / a[k, k] is stored in a[i, k]
    and a[i, j] -= l_i a[k, j] for i, j > k.  Blocked as LAPACK dgetrf is (LU_BLOCK columns
    factorised at a time, their updates to the other columns delayed and applied in one
    tiled pass), which changes when each update happens, never the order in which an element
    receives them (increasing k), so the bits are the unblocked loop's."""
    n = a.shape[0]
    for k0 in range(0, n, LU_BLOCK):
        k1 = min(k0 + LU_BLOCK, n)
        # the panel: columns k0 .. k1-1, all rows below k0, unblocked
        for k in range(k0, k1):
            p = k
            big = abs(a[k, k])
            for i in range(k + 1, n):
                if abs(a[i, k]) > big:
                    big = abs(a[i, k])
                    p = i
            piv[k] = p
            if big == 0.0:
                return k + 1
            if p != k:
                for j in range(n):
                    t = a[k, j]
                    a[k, j] = a[p, j]
                    a[p, j] = t
            pivot = a[k, k]
            u = a[k, k + 1 : k1]
            for i in range(k + 1, n):
                lik = a[i, k] / pivot
                a[i, k] = lik
                row = a[i, k + 1 : k1]
                for j in range(len(row)):
                    row[j] -= lik * u[j]
        # the block's rows of U right of the panel: a forward substitution with its L
        for i in range(k0 + 1, k1):
            row = a[i, k1:n]
            for k in range(k0, i):
                lik = a[i, k]
                u = a[k, k1:n]
                for j in range(len(row)):
                    row[j] -= lik * u[j]
        # the rest of the matrix: the block's k1 - k0 updates in one pass
        _trailing_update(a, k0, k1, k1, k1)
    return 0


# ---------------------------------------------------------------------------------------------
# Triangular solves


@helper
def _permute(piv: np.ndarray, x: np.ndarray) -> None:
    """x <- P x: the interchanges of the factorisation applied in order, k = 0 .. n-1."""
    for k in range(len(piv)):
        p = piv[k]
        if p != k:
            t = x[k]
            x[k] = x[p]
            x[p] = t


@helper
def _lower_solve(lu: np.ndarray, x: np.ndarray) -> None:
    """x <- L^-1 x, L unit lower triangular: x_i = x_i - l_i0 x_0 - l_i1 x_1 - ... - l_i,i-1
    x_{i-1}, the subtractions in this order.  Four rows at a time (four independent chains of
    subtractions, the same ones)."""
    n = len(x)
    i = 0
    while i + 4 <= n:
        s0 = x[i]
        s1 = x[i + 1]
        s2 = x[i + 2]
        s3 = x[i + 3]
        for k in range(i):
            xk = x[k]
            s0 -= lu[i, k] * xk
            s1 -= lu[i + 1, k] * xk
            s2 -= lu[i + 2, k] * xk
            s3 -= lu[i + 3, k] * xk
        s1 -= lu[i + 1, i] * s0
        s2 -= lu[i + 2, i] * s0
        s2 -= lu[i + 2, i + 1] * s1
        s3 -= lu[i + 3, i] * s0
        s3 -= lu[i + 3, i + 1] * s1
        s3 -= lu[i + 3, i + 2] * s2
        x[i] = s0
        x[i + 1] = s1
        x[i + 2] = s2
        x[i + 3] = s3
        i += 4
    while i < n:
        s = x[i]
        for k in range(i):
            s -= lu[i, k] * x[k]
        x[i] = s
        i += 1


@helper
def _upper_solve(lu: np.ndarray, x: np.ndarray) -> None:
    """x <- U^-1 x: for i = n-1 down to 0, x_i = (x_i - u_i,n-1 x_{n-1} - ... - u_i,i+1 x_{i+1})
    / u_ii, the subtractions in this (decreasing column) order.  Four rows at a time."""
    n = len(x)
    i = n
    while i >= 4:
        i0 = i - 4
        s0 = x[i0]
        s1 = x[i0 + 1]
        s2 = x[i0 + 2]
        s3 = x[i0 + 3]
        # the columns right of the group (decreasing k), then the triangle inside it
        for k in range(n - 1, i - 1, -1):
            xk = x[k]
            s0 -= lu[i0, k] * xk
            s1 -= lu[i0 + 1, k] * xk
            s2 -= lu[i0 + 2, k] * xk
            s3 -= lu[i0 + 3, k] * xk
        s3 = s3 / lu[i0 + 3, i0 + 3]
        s2 = (s2 - lu[i0 + 2, i0 + 3] * s3) / lu[i0 + 2, i0 + 2]
        s1 = ((s1 - lu[i0 + 1, i0 + 3] * s3) - lu[i0 + 1, i0 + 2] * s2) / lu[i0 + 1, i0 + 1]
        s0 = (((s0 - lu[i0, i0 + 3] * s3) - lu[i0, i0 + 2] * s2) - lu[i0, i0 + 1] * s1) / lu[i0, i0]
        x[i0] = s0
        x[i0 + 1] = s1
        x[i0 + 2] = s2
        x[i0 + 3] = s3
        i = i0
    while i > 0:
        i -= 1
        s = x[i]
        for k in range(n - 1, i, -1):
            s -= lu[i, k] * x[k]
        x[i] = s / lu[i, i]


@kernel
def solve_vector(lu: np.ndarray, piv: np.ndarray, x: np.ndarray) -> None:
    """x <- A^-1 x = U^-1 L^-1 P x in place."""
    _permute(piv, x)
    _lower_solve(lu, x)
    _upper_solve(lu, x)


@kernel
def solve_columns(lu: np.ndarray, piv: np.ndarray, x: np.ndarray) -> None:
    """X <- A^-1 X in place for an (n, m) X, column by column with the arithmetic of
    solve_vector (the same bits as solving each column alone)."""
    column = np.empty(x.shape[0])
    for c in range(x.shape[1]):
        for i in range(x.shape[0]):
            column[i] = x[i, c]
        _permute(piv, column)
        _lower_solve(lu, column)
        _upper_solve(lu, column)
        for i in range(x.shape[0]):
            x[i, c] = column[i]


@helper
def _upper_transpose_solve(lu: np.ndarray, x: np.ndarray) -> None:
    """x <- U^-T x (U^T is lower triangular): for k = 0 .. n-1, x_k /= u_kk, then
    x_i -= u_ki x_k for i > k (row k of U, read in order)."""
    n = len(x)
    for k in range(n):
        xk = x[k] / lu[k, k]
        x[k] = xk
        for i in range(k + 1, n):
            x[i] -= lu[k, i] * xk


@helper
def _lower_transpose_solve(lu: np.ndarray, x: np.ndarray) -> None:
    """x <- L^-T x (L^T is unit upper triangular): for k = n-1 down to 0, x_i -= l_ki x_k
    for i < k."""
    for k in range(len(x) - 1, 0, -1):
        xk = x[k]
        for i in range(k):
            x[i] -= lu[k, i] * xk


# ---------------------------------------------------------------------------------------------
# Condition number


@kernel
def norm_1(a: np.ndarray) -> float:
    """||A||_1 = max_j sum_i |a_ij|, each column summed in increasing i."""
    sums = np.zeros(a.shape[1])
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            sums[j] += abs(a[i, j])
    best = 0.0
    for j in range(a.shape[1]):
        if sums[j] > best or sums[j] != sums[j]:
            best = sums[j]
    return best


@helper
def _abs_sum(x: np.ndarray) -> float:
    s = 0.0
    for i in range(len(x)):
        s += abs(x[i])
    return s


@helper
def _first_abs_max(x: np.ndarray) -> int:
    """The first index of the largest |x_i| (BLAS idamax)."""
    j = 0
    big = abs(x[0])
    for i in range(1, len(x)):
        if abs(x[i]) > big:
            big = abs(x[i])
            j = i
    return j


@helper
def _sign_vector(x: np.ndarray, sign: np.ndarray) -> bool:
    """x_i <- +1 if x_i >= 0 else -1; returns whether this equals the previous ``sign``, which
    it then becomes."""
    same = True
    for i in range(len(x)):
        s = 1.0 if x[i] >= 0.0 else -1.0
        if s != sign[i]:
            same = False
        x[i] = s
        sign[i] = s
    return same


@kernel
def inverse_norm_estimate(lu: np.ndarray, iterations: int) -> float:
    """A lower bound of ||A^-1||_1 = ||U^-1 L^-1||_1 (P only permutes the columns of A^-1)
    from the LU factors: Hager's method with Higham's refinements, step for step LAPACK
    dlacn2 (ITMAX = ``iterations``), called with kase 1 = x <- U^-1 L^-1 x and kase 2 =
    x <- L^-T U^-T x as dgecon does.  O(n^2) per product, at most 2 ``iterations`` + 1 of them.

    The estimate maximises ||B x||_1 over the vertices of the unit 1-ball: B = A^-1, x = e/n
    first, then e_j for j the first largest |entry| of B^T sign(B x), until the sign vector
    repeats or the estimate stops growing (then the larger of the last two is kept, where
    dlacn2 keeps the last: both are ||B x||_1 of a unit x); last, x_i = (-1)^i (1 + i / (n - 1))
    guards against matrices where that ascent is misled (Higham 1988, ACM TOMS 14, 381-396).
    The sums of |x_i| run in increasing i."""
    n = lu.shape[0]
    x = np.full(n, 1.0 / n)
    _lower_solve(lu, x)
    _upper_solve(lu, x)
    if n == 1:
        return abs(x[0])
    est = _abs_sum(x)
    sign = np.zeros(n)
    _sign_vector(x, sign)
    _upper_transpose_solve(lu, x)
    _lower_transpose_solve(lu, x)
    j = _first_abs_max(x)
    step = 2
    while True:
        x[:] = 0.0
        x[j] = 1.0
        _lower_solve(lu, x)
        _upper_solve(lu, x)
        old = est
        est = _abs_sum(x)
        if _sign_vector(x, sign) or est <= old:  # the sign vector repeats, or no progress
            est = max(est, old)
            break
        _upper_transpose_solve(lu, x)
        _lower_transpose_solve(lu, x)
        last = j
        j = _first_abs_max(x)
        if x[last] == abs(x[j]) or step >= iterations:
            break
        step += 1
    for i in range(n):
        x[i] = (1.0 + i / (n - 1)) * (1.0 if i % 2 == 0 else -1.0)
    _lower_solve(lu, x)
    _upper_solve(lu, x)
    alt = 2.0 * (_abs_sum(x) / (3.0 * n))
    return alt if alt > est else est


# ---------------------------------------------------------------------------------------------
# Small products in a fixed order


@kernel
def dot(x: np.ndarray, y: np.ndarray) -> float:
    s = 0.0
    for i in range(len(x)):
        s += x[i] * y[i]
    return s


@kernel
def matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            s = 0.0
            for k in range(a.shape[1]):
                s += a[i, k] * b[k, j]
            out[i, j] = s


# ---------------------------------------------------------------------------------------------
# Least squares (Householder QR) and small SVDs


@kernel
def householder(r: np.ndarray, y: np.ndarray) -> None:
    """In place: r <- R (its upper k x k triangle; zeros below) and y <- Q^T y, where A = Q R,
    by k Householder reflections H_j = I - 2 v v^T / (v^T v) of the rows j .. m-1.

    Column j: s = sum_{i >= j} r_ij^2 (increasing i), alpha = -sign(r_jj) sqrt(s) (sign(0) = +),
    v = (r_jj - alpha, r_j+1,j, ..., r_m-1,j); every later column c (and y) becomes
    c - (2 (v . c) / (v . v)) v, the dot products summed in increasing i.  A zero column is
    left as it is (R_jj = 0)."""
    m, k = r.shape
    v = np.empty(m)
    for j in range(k):
        s = 0.0
        for i in range(j, m):
            s += r[i, j] * r[i, j]
        if s == 0.0:
            continue
        alpha = -math.sqrt(s) if r[j, j] >= 0.0 else math.sqrt(s)
        v[j] = r[j, j] - alpha
        vv = v[j] * v[j]
        for i in range(j + 1, m):
            v[i] = r[i, j]
            vv += v[i] * v[i]
        for c in range(j + 1, k):
            d = 0.0
            for i in range(j, m):
                d += v[i] * r[i, c]
            f = 2.0 * d / vv
            for i in range(j, m):
                r[i, c] -= f * v[i]
        d = 0.0
        for i in range(j, m):
            d += v[i] * y[i]
        f = 2.0 * d / vv
        for i in range(j, m):
            y[i] -= f * v[i]
        r[j, j] = alpha
        for i in range(j + 1, m):
            r[i, j] = 0.0


@kernel
def back_substitute(r: np.ndarray, x: np.ndarray) -> None:
    """x <- R^-1 x for the upper triangular R (_upper_solve)."""
    _upper_solve(r, x)


@kernel
def jacobi_singular_values(w: np.ndarray, out: np.ndarray) -> None:
    """Singular values of the square ``w`` (destroyed) by one-sided Jacobi (Hestenes): rotate
    pairs of columns (p < q, in order) until each pair is orthogonal to working precision,
    |c_p . c_q| <= 2^-52 ||c_p|| ||c_q||; the column norms are then the singular values.  Each
    rotation: zeta = (||c_q||^2 - ||c_p||^2) / (2 c_p . c_q), t = sign(zeta) / (|zeta| +
    sqrt(1 + zeta^2)), c = 1 / sqrt(1 + t^2), s = c t, (c_p, c_q) <- (c c_p - s c_q, s c_p + c c_q).
    ``out`` gets them in decreasing order."""
    n = w.shape[0]
    for _ in range(JACOBI_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(n):
                    alpha += w[i, p] * w[i, p]
                    beta += w[i, q] * w[i, q]
                    gamma += w[i, p] * w[i, q]
                if gamma == 0.0 or abs(gamma) <= 2.220446049250313e-16 * math.sqrt(alpha) * math.sqrt(beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                if abs(zeta) > 1e150:
                    t = 0.5 / zeta
                else:
                    t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                    if zeta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(n):
                    wp = w[i, p]
                    wq = w[i, q]
                    w[i, p] = c * wp - s * wq
                    w[i, q] = s * wp + c * wq
        if not rotated:
            break
    for j in range(n):
        s2 = 0.0
        for i in range(n):
            s2 += w[i, j] * w[i, j]
        out[j] = math.sqrt(s2)
    for j in range(1, n):  # insertion sort, decreasing
        v = out[j]
        i = j - 1
        while i >= 0 and out[i] < v:
            out[i + 1] = out[i]
            i -= 1
        out[i + 1] = v
