"""The compiled sums of panel.py (numba, compiled.py's settings: no fast-math, so no
reassociation and no fused multiply-add), loaded on the first field evaluation so that
importing the core loads no numba.  Each sum runs in a stated order, the same on every CPU:
the loops the compiler vectorises are over independent points, never over the terms of one
sum."""

from __future__ import annotations

import numpy as np

from flowform.compiled import kernel

#: Points per block: their sums stay in cache while the poles stream past.
POINT_BLOCK = 256


@kernel
def pole_sum(x: np.ndarray, y: np.ndarray, xs: np.ndarray, ys: np.ndarray, wr: np.ndarray,
             wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(re, im) of sum_k c_k / (z - z_k) at every z = x + i y, c_k = wr_k + i wi_k; a term at
    its own pole (z = z_k exactly) is 0.

    Each term: with (dx, dy) = z - z_k and r2 = dx^2 + dy^2, 1 / (z - z_k) = (dx - i dy) / r2
    = a - i b, a = dx inv, b = dy inv, inv = 1 / r2 (0 where r2 = 0), and the term is
    (a wr_k + b wi_k) + i (a wi_k - b wr_k).  Each point's sum runs over the poles in their
    order; points go POINT_BLOCK at a time, the loop over the points of a block innermost
    (independent sums: the compiler vectorises it without reordering any)."""
    m = len(x)
    re = np.zeros(m)
    im = np.zeros(m)
    for lo in range(0, m, POINT_BLOCK):
        hi = min(lo + POINT_BLOCK, m)
        xb = x[lo:hi]
        yb = y[lo:hi]
        rb = re[lo:hi]
        ib = im[lo:hi]
        for k in range(len(xs)):
            xk = xs[k]
            yk = ys[k]
            ar = wr[k]
            ai = wi[k]
            for i in range(hi - lo):
                dx = xb[i] - xk
                dy = yb[i] - yk
                r2 = dx * dx + dy * dy
                inv = 1.0 / r2
                if r2 == 0.0:
                    inv = 0.0
                a = dx * inv
                b = dy * inv
                rb[i] += a * ar + b * ai
                ib[i] += a * ai - b * ar
    return re, im


@kernel
def moments(ox: np.ndarray, oy: np.ndarray, wr: np.ndarray, wi: np.ndarray,
            terms: int) -> tuple[np.ndarray, np.ndarray]:
    """(re, im) of a_m = sum_k c_k o_k^m, m < ``terms``, o_k = ox_k + i oy_k: o_k^m by repeated
    complex multiplication (o^0 = 1, o^(m+1) = o^m o), times c_k, summed over k in order."""
    a_re = np.zeros(terms)
    a_im = np.zeros(terms)
    for k in range(len(ox)):
        pr = 1.0
        pi = 0.0
        for m in range(terms):
            a_re[m] += wr[k] * pr - wi[k] * pi
            a_im[m] += wr[k] * pi + wi[k] * pr
            pr, pi = pr * ox[k] - pi * oy[k], pr * oy[k] + pi * ox[k]
    return a_re, a_im


@kernel
def laurent(x: np.ndarray, y: np.ndarray, cx: float, cy: float, a_re: np.ndarray,
            a_im: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(re, im) of sum_m a_m / (z - c)^(m+1) at every z = x + i y by Horner's rule in
    q = 1 / (z - c) = (dx - i dy) / (dx^2 + dy^2): acc = a_M-1, acc <- acc q + a_m for
    m = M-2 .. 0, result acc q.  POINT_BLOCK points at a time, the points innermost."""
    n = len(x)
    re = np.empty(n)
    im = np.empty(n)
    qr = np.empty(POINT_BLOCK)
    qi = np.empty(POINT_BLOCK)
    top = len(a_re) - 1
    for lo in range(0, n, POINT_BLOCK):
        hi = min(lo + POINT_BLOCK, n)
        xb = x[lo:hi]
        yb = y[lo:hi]
        rb = re[lo:hi]
        ib = im[lo:hi]
        for i in range(hi - lo):
            dx = xb[i] - cx
            dy = yb[i] - cy
            r2 = dx * dx + dy * dy
            qr[i] = dx / r2
            qi[i] = -dy / r2
            rb[i] = a_re[top]
            ib[i] = a_im[top]
        for m in range(top - 1, -1, -1):
            mr = a_re[m]
            mi = a_im[m]
            for i in range(hi - lo):
                ar = rb[i]
                ai = ib[i]
                rb[i] = (ar * qr[i] - ai * qi[i]) + mr
                ib[i] = (ar * qi[i] + ai * qr[i]) + mi
        for i in range(hi - lo):
            ar = rb[i]
            ai = ib[i]
            rb[i] = ar * qr[i] - ai * qi[i]
            ib[i] = ar * qi[i] + ai * qr[i]
    return re, im
