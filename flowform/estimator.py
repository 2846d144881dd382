"""Bearing-only estimation of the relative state with an Unscented Kalman Filter (2.3.2.1).

State   s = (rho, phi, alpha)        distance, bearing, relative heading (conventions.py)
Process s_{k+1} = s_k + tc * f(s_k, U_L, U_F) + w_k,   w_k ~ N(0, Q)      (Eq. 17, 19)
        f is :func:`flowform.kinematics.relative_rates` (the model the kinematics tests check),
        applied to all sigma points at once; U_L and U_F are the inputs applied over the tick
        (the leader's is communicated, the follower's is its own).
Measure y_k = G s_k + n_k,  G = [[0, 1, 0], [0, 0, 1]],  n_k ~ N(0, R)          (Eq. 18)
        bearing and relative heading only: the distance is never measured.

Noise:  R = diag(bearing_noise_var, heading_noise_var) (paper: h = 3e-2 rad^2 on both);
        Q = diag(process_std)^2 * tc, i.e. ``process_std`` is a white-noise density per
        sqrt(second), so the filter's tuning does not depend on the tick.

Angles: phi and alpha live on the circle.  The sigma-point means are circular means and every
residual is wrapped to [-pi, pi), so the filter is unaffected when an angle crosses +-pi.
Sigma points with rho below ``RHO_MIN`` are evaluated at ``RHO_MIN`` (phi' divides by rho)
and the posterior rho is kept >= ``RHO_MIN``.

filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` does the filtering; this module
only supplies the model, the angle arithmetic, and an unscented transform vectorised over the
sigma points (17 % off a follower's step; equal to filterpy's own to rounding).
"""

from __future__ import annotations

import functools

import numpy as np

from flowform.conventions import wrap
from flowform.kinematics import relative_rates

#: Smallest distance (m) the filter's model evaluates; a closer guess is clamped.
RHO_MIN = 0.05


# The residuals run once per sigma point inside filterpy; wrapping the two angle components
# as plain floats is several times faster than numpy on arrays of two.
def residual_x(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b with the two angle components wrapped."""
    d = a - b
    d[1] = wrap(float(d[1]))
    d[2] = wrap(float(d[2]))
    return d


def residual_z(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b for measurements (phi, alpha), wrapped."""
    d = a - b
    d[0] = wrap(float(d[0]))
    d[1] = wrap(float(d[1]))
    return d


def _wrapped_unscented_transform(angles: slice):
    """filterpy's unscented transform, vectorised over the sigma points.

    filterpy's own ``unscented_transform`` loops over the sigma points in Python whenever the
    residual is not plain subtraction (ours wraps angles), one ``np.outer`` per point; this
    computes the same sums at once:  x = mean_fn(sigmas, Wm),  Y = wrap(sigmas - x) on the
    ``angles`` columns,  P = Y^T diag(Wc) Y + noise_cov.  It is passed to filterpy through its
    documented ``UT=`` argument of ``predict`` / ``update``; filterpy's ``residual_fn`` is
    then unused, the columns to wrap being fixed here (the residuals above wrap the same)."""

    def unscented_transform(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray,
                            noise_cov: np.ndarray | None = None, mean_fn=None, residual_fn=None
                            ) -> tuple[np.ndarray, np.ndarray]:
        x = mean_fn(sigmas, Wm)
        y = sigmas - x
        y[:, angles] = wrap(y[:, angles])
        cov = (y.T * Wc) @ y
        cov = 0.5 * (cov + cov.T)  # a matrix product is symmetric only to rounding; keep it exact
        return x, cov if noise_cov is None else cov + noise_cov

    return unscented_transform


#: The transforms of the state (angles phi, alpha at 1, 2) and of a measurement (at 0, 1).
UT_X = _wrapped_unscented_transform(slice(1, 3))
UT_Z = _wrapped_unscented_transform(slice(0, 2))


def _cholesky_upper(m: np.ndarray) -> np.ndarray:
    """Upper-triangular U with U^T U = m, the form filterpy's sigma points expect."""
    return np.linalg.cholesky(m).T


def mean_x(sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of state sigma points: arithmetic for rho, circular for the angles."""
    out = np.empty(3)
    out[0] = weights @ sigmas[:, 0]
    out[1:] = np.arctan2(weights @ np.sin(sigmas[:, 1:]), weights @ np.cos(sigmas[:, 1:]))
    return out


def mean_z(sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Circular weighted mean of measurement sigma points."""
    return np.arctan2(weights @ np.sin(sigmas), weights @ np.cos(sigmas))


def process_model(sigmas: np.ndarray, dt: float, leader_input: tuple[float, float],
                  follower_input: tuple[float, float]) -> np.ndarray:
    """One Euler step s + dt f(s) of the relative kinematics (Eq. 17, 19) for (3,) or (K, 3)
    states, f = :func:`flowform.kinematics.relative_rates` evaluated with rho >= ``RHO_MIN``
    (only phi' divides by rho)."""
    s = np.asarray(sigmas, dtype=float)
    floored = s.copy()
    floored[..., 0] = np.maximum(s[..., 0], RHO_MIN)
    return s + dt * relative_rates(floored, leader_input, follower_input)


def measurement_model(s: np.ndarray) -> np.ndarray:
    """y = G s: the bearing and the relative heading (Eq. 18)."""
    return s[1:].copy()


@functools.cache
def _filterpy() -> tuple[type, type]:
    """(MerweScaledSigmaPoints, the UKF class) from filterpy, imported on the first filterpy
    filter: filterpy imports scipy.stats, about a second of every process's start otherwise
    (the batched filter does not need it)."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    class VectorisedUKF(UnscentedKalmanFilter):
        """filterpy's UKF with the process model applied to all sigma points in one call (the
        model is vectorised; filterpy calls ``fx`` once per point)."""

        def compute_process_sigmas(self, dt, fx=None, **fx_args):
            sigmas = self.points_fn.sigma_points(self.x, self.P)
            self.sigmas_f[:] = (fx or self.fx)(sigmas, dt, **fx_args)

    return MerweScaledSigmaPoints, VectorisedUKF


class RelativeStateEstimator:
    """UKF on (rho, phi, alpha) for one follower.

    Args:
        tc: tick, s.
        first_measurement: (phi, alpha) measured at tick 0; the angles start there.
        initial_distance: the guess of rho at tick 0 (not the truth).
        params: the scenario's ``estimator`` section.
    """

    def __init__(self, tc: float, first_measurement: tuple[float, float], initial_distance: float,
                 params: dict) -> None:
        merwe_points, vectorised_ukf = _filterpy()
        points = merwe_points(3, alpha=params["sigma_alpha"], beta=params["sigma_beta"],
                              kappa=params["sigma_kappa"], subtract=residual_x, sqrt_method=_cholesky_upper)
        ukf = vectorised_ukf(dim_x=3, dim_z=2, dt=tc, hx=measurement_model, fx=process_model,
                             points=points, x_mean_fn=mean_x, z_mean_fn=mean_z,
                             residual_x=residual_x, residual_z=residual_z)
        ukf.x = np.array([initial_distance, wrap(first_measurement[0]), wrap(first_measurement[1])])
        ukf.P = np.diag(np.square(params["initial_std"]))
        ukf.Q = np.diag(np.square(params["process_std"])) * tc
        ukf.R = np.diag([params["bearing_noise_var"], params["heading_noise_var"]])
        self.ukf = ukf

    @property
    def x(self) -> np.ndarray:
        """Current estimate (rho, phi, alpha)."""
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:  # noqa: N802 - filterpy's name for the covariance
        """Current 3x3 covariance."""
        return self.ukf.P

    def predict(self, leader_input: tuple[float, float], follower_input: tuple[float, float]) -> None:
        """Propagate over one tick under the inputs applied during it."""
        self.ukf.predict(UT=UT_X, leader_input=leader_input, follower_input=follower_input)

    def update(self, measurement: tuple[float, float]) -> None:
        """Correct with a measured (phi, alpha)."""
        self.ukf.update(np.asarray(measurement, dtype=float), UT=UT_Z)
        x = self.ukf.x
        x[1:] = wrap(x[1:])
        if x[0] < RHO_MIN:
            x[0] = RHO_MIN
