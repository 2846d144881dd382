"""Every follower's UKF of one tick as one batch step (a compiled loop, ukf_kernel.py).

The same filter as :class:`flowform.estimator.RelativeStateEstimator` (the reference, run by
filterpy), written out for stacked arrays: F followers' states ``x`` (F, 3) and covariances
``P`` (F, 3, 3), their 2n+1 = 7 sigma points (F, 7, 3).  Step by step, as filterpy does it:

predict  chi = sigma_points(x, P)          Van der Merwe's scaled points: x, x +- U_k, with
                                           U^T U = (lambda + n) P and the angles wrapped
         chi' = chi + tc f(chi; U_L, U_F)  estimator.process_model (floor RHO_MIN)
         x = mean_x(chi'),  P = sum_i Wc_i r_i r_i^T + Q,  r_i = wrap(chi'_i - x)
         chi = sigma_points(x, P)          filterpy draws the points again from the prior
update   Z_i = G chi_i,  z = circular mean,  S = sum_i Wc_i e_i e_i^T + R,  e_i = wrap(Z_i - z)
         Pxz = sum_i Wc_i r_i e_i^T,  K = Pxz S^-1
         x = x + K wrap(y - z),  P = P - K S K^T,  then angles wrapped and rho >= RHO_MIN

Layout: the filters' states are kept per slot, ``x`` (F, 3) and ``P`` (F, 3, 3); a step runs
the compiled kernel (ukf_kernel.py) over the rows stepped, one filter after another in plain
loops, so that the cost is arithmetic, not numpy calls: at 100 followers the kernel takes
about a tenth of the vectorised numpy step it replaced.

Determinism: every reduction (over sigma points, over matrix dimensions) is a fixed sequence
of scalar operations, never a BLAS product whose blocking may depend on the array's size, and
so is the closed-form Cholesky factor.  So a follower's result depends
on its own inputs only, not on how many followers share the batch or in which order: grouping
the followers over processes gives the same bits (tested).  It agrees with filterpy to
rounding (1e-9 over 10 000 ticks, tested), not bit for bit, which is why the scenario names
the implementation (``estimator.implementation``).
"""

from __future__ import annotations

import numpy as np

from flowform.conventions import wrap

N_STATE = 3


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Van der Merwe's scaled sigma-point weights (Wm, Wc) for an n-dimensional state, with
    lambda = alpha^2 (n + kappa) - n: written as filterpy's MerweScaledSigmaPoints computes
    them (the same expressions, so the same bits; tested), so that this filter does not
    import filterpy, which with scipy.stats takes about a second to import."""
    lambda_ = (alpha * alpha) * (n + kappa) - n
    c = .5 / (n + lambda_)
    Wc = np.full(2 * n + 1, c)
    Wm = np.full(2 * n + 1, c)
    Wc[0] = lambda_ / (n + lambda_) + (1 - (alpha * alpha) + beta)
    Wm[0] = lambda_ / (n + lambda_)
    return Wm, Wc


def _kernels():
    """ukf_kernel, imported on first use: a process that steps no batched filter does not pay
    numba's import (about 0.2 s)."""
    from flowform import ukf_kernel

    return ukf_kernel


def cholesky3(m: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L L^T = m for stacked (..., 3, 3) symmetric positive-definite m
    (the closed form the filter uses; numpy.linalg.cholesky to rounding).

    Raises numpy.linalg.LinAlgError where a matrix is not positive definite."""
    m = np.ascontiguousarray(m, dtype=float)
    out = np.zeros((m.size // 9, 3, 3))
    if _kernels().cholesky_all(m.reshape(-1, 3, 3), out):
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    return out.reshape(m.shape)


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
        self.scale = (alpha * alpha) * (N_STATE + kappa)  # lambda + n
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

    def step(self, rows: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
             measurements: np.ndarray) -> None:
        """Predict and update the filters of ``rows`` (slot indices) over one tick.

        Args:
            rows: (M,) slots to step (the others keep their state).
            leader_inputs, follower_inputs: (M, 2) the (v, omega) applied over the last tick.
            measurements: (M, 2) measured (phi, alpha) of this tick.

        Raises numpy.linalg.LinAlgError (and changes no slot) if a covariance stops being
        positive definite, as filterpy's filter does.
        """
        rows = np.asarray(rows, dtype=np.intp)
        if len(rows) == 0:
            return
        self.x[rows], self.P[rows] = self.advance(self.x[rows], self.P[rows], leader_inputs, follower_inputs,
                                                  measurements)

    def advance(self, x: np.ndarray, P: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
                measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` of M filters in the states ``x`` (M, 3), ``P`` (M, 3, 3) given here
        instead of slots': their states after it, (M, 3) and (M, 3, 3).  Raises
        numpy.linalg.LinAlgError if a covariance stops being positive definite."""
        # C-ordered writable float arrays (copied only if not): one compiled version of the kernel
        arrays = [np.require(a, dtype=float, requirements=("C", "W", "A"))
                  for a in (x, P, leader_inputs, follower_inputs, measurements)]
        out_x, out_P = np.empty((len(arrays[0]), N_STATE)), np.empty((len(arrays[0]), N_STATE, N_STATE))
        if _kernels().advance_all(*arrays, self.Wm, self.Wc, self.scale, self.tc, self.Q, self.R, out_x, out_P):
            raise np.linalg.LinAlgError("Matrix is not positive definite")
        return out_x, out_P
