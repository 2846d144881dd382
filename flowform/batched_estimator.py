"""Every follower's UKF of one tick as one vectorised step over (followers x sigma points).

The same filter as :class:`flowform.estimator.RelativeStateEstimator` (the reference, run by
filterpy), written out on stacked arrays: F followers' states ``x`` (F, 3) and covariances
``P`` (F, 3, 3), their 2n+1 = 7 sigma points (F, 7, 3).  Step by step, as filterpy does it:

predict  chi = sigma_points(x, P)          Van der Merwe's scaled points: x, x +- U_k, with
                                           U^T U = (lambda + n) P and the angles wrapped
         chi' = chi + tc f(chi; U_L, U_F)  estimator.process_model (floor RHO_MIN)
         x = mean_x(chi'),  P = sum_i Wc_i r_i r_i^T + Q,  r_i = wrap(chi'_i - x)
         chi = sigma_points(x, P)          filterpy draws the points again from the prior
update   Z_i = G chi_i,  z = circular mean,  S = sum_i Wc_i e_i e_i^T + R,  e_i = wrap(Z_i - z)
         Pxz = sum_i Wc_i r_i e_i^T,  K = Pxz S^-1
         x = x + K wrap(y - z),  P = P - K S K^T,  then angles wrapped and rho >= RHO_MIN

Layout: inside a step the arrays are component-major, the followers last and contiguous:
x (3, M), P (3, 3, M), sigma points (7, 3, M).  Every operation then runs over M followers at
once and every sum over sigma points adds 7 contiguous rows, which is 5x faster than summing
the middle axis of (M, 7, 3); the 3x3 Cholesky factor is its closed form on those rows.  The
filters' state between steps is kept per slot: ``x`` (F, 3), ``P`` (F, 3, 3).

Determinism: every reduction (over sigma points, over matrix dimensions) is a fixed sequence
of element-wise operations (row after row), never a BLAS product whose blocking may depend on
the array's size, and so is the closed-form Cholesky factor.  So a follower's result depends
on its own inputs only, not on how many followers share the batch or in which order: grouping
the followers over processes gives the same bits (tested).  It agrees with filterpy to
rounding (1e-9 over 10 000 ticks, tested), not bit for bit, which is why the scenario names
the implementation (``estimator.implementation``).
"""

from __future__ import annotations

import numpy as np

from flowform.conventions import wrap
from flowform.estimator import RHO_MIN
from flowform.kinematics import relative_rates_of

N_STATE = 3
N_SIGMA = 2 * N_STATE + 1


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Van der Merwe's scaled sigma-point weights (Wm, Wc) for an n-dimensional state, with
    lambda = alpha^2 (n + kappa) - n: written as filterpy's MerweScaledSigmaPoints computes
    them (the same expressions, so the same bits; tested), so that this filter does not
    import filterpy, which with scipy.stats takes about a second to import."""
    lambda_ = alpha**2 * (n + kappa) - n
    c = .5 / (n + lambda_)
    Wc = np.full(2 * n + 1, c)
    Wm = np.full(2 * n + 1, c)
    Wc[0] = lambda_ / (n + lambda_) + (1 - alpha**2 + beta)
    Wm[0] = lambda_ / (n + lambda_)
    return Wm, Wc


def _lower_factor(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """(l00, l10, l20, l11, l21, l22) of L L^T = a for symmetric positive-definite a (3, 3, M),
    each (M,): the closed form, row by row.  numpy.linalg.LinAlgError if some a is not
    positive definite (a pivot <= 0 or not a number), as numpy.linalg.cholesky raises."""
    # each pivot checked before its square root (NaN compares False), which then never warns
    if not (a[0, 0] > 0.0).all():
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    l00 = np.sqrt(a[0, 0])
    l10, l20 = a[1, 0] / l00, a[2, 0] / l00
    d1 = a[1, 1] - l10 * l10
    if not (d1 > 0.0).all():
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    l11 = np.sqrt(d1)
    l21 = (a[2, 1] - l20 * l10) / l11
    d2 = a[2, 2] - l20 * l20 - l21 * l21
    if not (d2 > 0.0).all():
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    return l00, l10, l20, l11, l21, np.sqrt(d2)


def cholesky3(m: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L L^T = m for stacked (..., 3, 3) symmetric positive-definite m
    (the closed form the filter uses; numpy.linalg.cholesky to rounding).

    Raises numpy.linalg.LinAlgError where a matrix is not positive definite."""
    m = np.asarray(m, dtype=float)
    a = np.moveaxis(m.reshape(-1, 3, 3), 0, -1)
    l00, l10, l20, l11, l21, l22 = _lower_factor(a)
    out = np.zeros((3, 3) + l00.shape)
    out[0, 0], out[1, 0], out[2, 0], out[1, 1], out[2, 1], out[2, 2] = l00, l10, l20, l11, l21, l22
    return np.moveaxis(out, -1, 0).reshape(m.shape)


def _weighted_sum(weights: np.ndarray, values: np.ndarray) -> np.ndarray:
    """sum_i w_i values[i] over the sigma-point axis 0 (7 rows, added in order i = 0, 1, ...)."""
    return (values * weights.reshape((-1,) + (1,) * (values.ndim - 1))).sum(axis=0)


def _weighted_outer(weights: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum_i w_i a_i b_i^T for a (7, m, M), b (7, n, M): (m, n, M), summed as _weighted_sum."""
    return ((a * weights[:, None, None])[:, :, None, :] * b[:, None, :, :]).sum(axis=0)


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, k, M) @ (k, n, M) per follower, summed over k in a fixed order (element-wise, no BLAS)."""
    acc = a[:, 0, None, :] * b[None, 0, :, :]
    for j in range(1, a.shape[1]):
        acc = acc + a[:, j, None, :] * b[None, j, :, :]
    return acc


def _circular_mean(weights: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Weighted circular mean over the sigma-point axis 0 (estimator.mean_x / mean_z)."""
    return np.arctan2(_weighted_sum(weights, np.sin(angles)), _weighted_sum(weights, np.cos(angles)))


def _symmetric(m: np.ndarray) -> np.ndarray:
    """(m + m^T) / 2 of (k, k, M): a sum of outer products is symmetric only to rounding."""
    return 0.5 * (m + m.transpose(1, 0, 2))


class BatchedEstimator:
    """F relative-state UKFs (one per slot) stepped together.

    Args:
        tc: tick, s.
        params: the scenario's ``estimator`` section (the same for every slot).
        slots: number of filters F.
    """

    def __init__(self, tc: float, params: dict, slots: int) -> None:
        alpha, kappa = params["sigma_alpha"], params["sigma_kappa"]
        self.Wm, self.Wc = merwe_weights(N_STATE, alpha, params["sigma_beta"], kappa)
        self.scale = alpha ** 2 * (N_STATE + kappa)  # lambda + n
        self.tc = tc
        self.initial_P = np.diag(np.square(params["initial_std"]))
        self.Q = np.diag(np.square(params["process_std"])) * tc
        self.R = np.diag([params["bearing_noise_var"], params["heading_noise_var"]])
        self.x = np.zeros((slots, N_STATE))
        self.P = np.tile(self.initial_P, (slots, 1, 1))

    def start(self, slot: int, first_measurement: tuple[float, float], initial_distance: float) -> None:
        """(Re)start one filter from a measured (phi, alpha) and a guessed rho (as
        RelativeStateEstimator's constructor does); the other slots are untouched."""
        self.x[slot] = (initial_distance, wrap(float(first_measurement[0])), wrap(float(first_measurement[1])))
        self.P[slot] = self.initial_P

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """(7, 3, M) points x, x + U_k, x - U_k (k = 0..2) of x (3, M), P (3, 3, M), with
        U = chol((lambda + n) P)^T (row k of U is column k of L), the angles wrapped."""
        l00, l10, l20, l11, l21, l22 = _lower_factor(self.scale * P)
        rows = np.zeros((N_STATE, N_STATE, x.shape[1]))
        rows[0, 0], rows[0, 1], rows[0, 2], rows[1, 1], rows[1, 2], rows[2, 2] = l00, l10, l20, l11, l21, l22
        sigmas = np.empty((N_SIGMA, N_STATE, x.shape[1]))
        sigmas[0] = x
        sigmas[1:1 + N_STATE] = x + rows
        sigmas[1 + N_STATE:] = x - rows
        sigmas[1:, 1:] = wrap(sigmas[1:, 1:])
        return sigmas

    def _state_transform(self, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The mean (3, M) of state points (7, 3, M) and their residuals, angles wrapped."""
        x = np.empty(sigmas.shape[1:])
        x[0] = _weighted_sum(self.Wm, sigmas[:, 0])
        x[1:] = _circular_mean(self.Wm, sigmas[:, 1:])
        r = sigmas - x
        r[:, 1:] = wrap(r[:, 1:])
        return x, r

    def step(self, rows: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
             measurements: np.ndarray) -> None:
        """Predict and update the filters of ``rows`` (slot indices) over one tick.

        Args:
            rows: (M,) slots to step (the others keep their state).
            leader_inputs, follower_inputs: (M, 2) the (v, omega) applied over the last tick.
            measurements: (M, 2) measured (phi, alpha) of this tick.
        """
        rows = np.asarray(rows, dtype=np.intp)
        if len(rows) == 0:
            return
        self.x[rows], self.P[rows] = self.advance(self.x[rows], self.P[rows], leader_inputs, follower_inputs,
                                                  measurements)

    def advance(self, x: np.ndarray, P: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
                measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` of M filters in the states ``x`` (M, 3), ``P`` (M, 3, 3) given here
        instead of slots': their states after it, (M, 3) and (M, 3, 3).  (``flowform replay``
        checks every tick of a recording at once this way, from the states it recorded.)"""
        u_l = np.asarray(leader_inputs, dtype=float).T
        u_f = np.asarray(follower_inputs, dtype=float).T
        # predict: chi' = chi + tc f(chi) with rho >= RHO_MIN in f (estimator.process_model)
        chi = self.sigma_points(np.asarray(x, dtype=float).T, np.asarray(P, dtype=float).transpose(1, 2, 0))
        rates = relative_rates_of(np.maximum(chi[:, 0], RHO_MIN), chi[:, 1], chi[:, 2], u_l, u_f)
        for d in range(N_STATE):
            chi[:, d] = chi[:, d] + self.tc * rates[d]
        x, r = self._state_transform(chi)
        P = _symmetric(_weighted_outer(self.Wc, r, r)) + self.Q[:, :, None]
        # update, from points drawn again around the prior (filterpy's order)
        chi = self.sigma_points(x, P)
        r = chi - x
        r[:, 1:] = wrap(r[:, 1:])
        z_sig = chi[:, 1:]
        z = _circular_mean(self.Wm, z_sig)
        e = wrap(z_sig - z)
        S = _symmetric(_weighted_outer(self.Wc, e, e)) + self.R[:, :, None]
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        SI = np.empty_like(S)
        SI[0, 0], SI[1, 1] = S[1, 1] / det, S[0, 0] / det
        SI[0, 1], SI[1, 0] = -S[0, 1] / det, -S[1, 0] / det
        K = _matmul(_weighted_outer(self.Wc, r, e), SI)
        innovation = wrap(np.asarray(measurements, dtype=float).T - z)
        x = x + K[:, 0] * innovation[0] + K[:, 1] * innovation[1]
        P = P - _matmul(K, _matmul(S, K.transpose(1, 0, 2)))
        x[1:] = wrap(x[1:])
        x[0] = np.maximum(x[0], RHO_MIN)
        return x.T, P.transpose(2, 0, 1)
