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

Determinism: every reduction (over sigma points, over matrix dimensions) is a fixed sequence
of element-wise operations (numpy sums fewer than 8 terms in order), never a BLAS product whose
blocking may depend on the array's size; the 2x2 inverse is the closed form and the Cholesky
factors come from LAPACK one matrix at a time.  So a
follower's result depends on its own inputs only, not on how many followers share the batch
or in which order: grouping the followers over processes gives the same bits (tested).  It
agrees with filterpy to rounding (1e-9 over 10 000 ticks, tested), not bit for bit, which is
why the scenario names the implementation (``estimator.implementation``).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints

from flowform.conventions import wrap
from flowform.estimator import RHO_MIN, process_model

N_STATE = 3
N_SIGMA = 2 * N_STATE + 1


def cholesky3(m: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L L^T = m for stacked (..., 3, 3) symmetric positive-definite m
    (LAPACK, one matrix at a time: each factor is the same whatever else the stack holds).

    Raises numpy.linalg.LinAlgError where a matrix is not positive definite (as filterpy's
    ``numpy.linalg.cholesky`` does)."""
    return np.linalg.cholesky(m)


def _weighted_sum(weights: np.ndarray, values: np.ndarray) -> np.ndarray:
    """sum_i w_i values[:, i] over the sigma-point axis 1 (7 terms, summed in order i = 0, 1, ...
    element by element: numpy adds fewer than 8 terms sequentially, whatever the batch size)."""
    shape = (1, len(weights)) + (1,) * (values.ndim - 2)
    return (values * weights.reshape(shape)).sum(axis=1)


def _weighted_outer(weights: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum_i w_i a_i b_i^T for a (F, K, m), b (F, K, n): (F, m, n), summed as _weighted_sum."""
    return ((a * weights[None, :, None])[:, :, :, None] * b[:, :, None, :]).sum(axis=1)


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, m, k) @ (F, k, n) summed over k in a fixed order (element-wise, no BLAS)."""
    acc = a[:, :, 0, None] * b[:, None, 0, :]
    for j in range(1, a.shape[2]):
        acc = acc + a[:, :, j, None] * b[:, None, j, :]
    return acc


def _circular_mean(weights: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Weighted circular mean over the sigma-point axis 1 (estimator.mean_x / mean_z)."""
    return np.arctan2(_weighted_sum(weights, np.sin(angles)), _weighted_sum(weights, np.cos(angles)))


class BatchedEstimator:
    """F relative-state UKFs (one per slot) stepped together.

    Args:
        tc: tick, s.
        params: the scenario's ``estimator`` section (the same for every slot).
        slots: number of filters F.
    """

    def __init__(self, tc: float, params: dict, slots: int) -> None:
        points = MerweScaledSigmaPoints(N_STATE, alpha=params["sigma_alpha"], beta=params["sigma_beta"],
                                        kappa=params["sigma_kappa"])
        self.Wm, self.Wc = np.asarray(points.Wm, dtype=float), np.asarray(points.Wc, dtype=float)
        self.scale = points.alpha ** 2 * (N_STATE + points.kappa)  # lambda + n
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
        """(F, 7, 3) points x, x + U_k, x - U_k (k = 0..2), U = chol((lambda + n) P)^T, angles wrapped."""
        lower = cholesky3(self.scale * P)
        rows = np.swapaxes(lower, 1, 2)  # U = L^T: row k of U is column k of L
        sigmas = np.empty((len(x), N_SIGMA, N_STATE))
        sigmas[:, 0] = x
        sigmas[:, 1:1 + N_STATE] = x[:, None, :] + rows
        sigmas[:, 1 + N_STATE:] = x[:, None, :] - rows
        sigmas[:, 1:, 1:] = wrap(sigmas[:, 1:, 1:])
        return sigmas

    def _state_transform(self, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.empty((len(sigmas), N_STATE))
        x[:, 0] = _weighted_sum(self.Wm, sigmas[:, :, 0])
        x[:, 1:] = _circular_mean(self.Wm, sigmas[:, :, 1:])
        r = sigmas - x[:, None, :]
        r[:, :, 1:] = wrap(r[:, :, 1:])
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
        u_l, u_f = np.asarray(leader_inputs, dtype=float), np.asarray(follower_inputs, dtype=float)
        # predict
        chi = self.sigma_points(self.x[rows], self.P[rows])
        chi = process_model(chi, self.tc, (u_l[:, 0, None], u_l[:, 1, None]), (u_f[:, 0, None], u_f[:, 1, None]))
        x, r = self._state_transform(chi)
        P = _weighted_outer(self.Wc, r, r)
        P = 0.5 * (P + np.swapaxes(P, 1, 2)) + self.Q
        # update, from points drawn again around the prior (filterpy's order)
        chi = self.sigma_points(x, P)
        r = chi - x[:, None, :]
        r[:, :, 1:] = wrap(r[:, :, 1:])
        z_sig = chi[:, :, 1:]
        z = _circular_mean(self.Wm, z_sig)
        e = wrap(z_sig - z[:, None, :])
        S = _weighted_outer(self.Wc, e, e)
        S = 0.5 * (S + np.swapaxes(S, 1, 2)) + self.R
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        SI = np.empty_like(S)
        SI[:, 0, 0], SI[:, 1, 1] = S[:, 1, 1] / det, S[:, 0, 0] / det
        SI[:, 0, 1], SI[:, 1, 0] = -S[:, 0, 1] / det, -S[:, 1, 0] / det
        Pxz = _weighted_outer(self.Wc, r, e)
        K = _matmul(Pxz, SI)
        innovation = wrap(np.asarray(measurements, dtype=float) - z)
        x = x + K[:, :, 0] * innovation[:, 0, None] + K[:, :, 1] * innovation[:, 1, None]
        P = P - _matmul(K, _matmul(S, np.swapaxes(K, 1, 2)))
        x[:, 1:] = wrap(x[:, 1:])
        x[:, 0] = np.maximum(x[:, 0], RHO_MIN)
        self.x[rows] = x
        self.P[rows] = P
