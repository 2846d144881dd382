"""Observability-aware bearing excitation: make the line of sight turn when bearings say
nothing about the distance (the paper is silent; derived here).

*Why bearings lose the range.*  In bearings-only target motion analysis the range is
observable only if the line of sight (LOS) turns relative to what the known own-motion
explains; an observer that moves parallel to the target sees a constant bearing for every
range (Nardone & Aidala, "Observability criteria for bearings-only target motion analysis",
IEEE Trans. Aerosp. Electron. Syst. 17(2), 1981).  The same holds for a leader-follower pair
with bearing-only sensing (Mariottini et al., "Vision-based localization for leader-follower
formation control", IEEE Trans. Robotics 25(6), 2009: the pair is unobservable when the robots
drive parallel and straight).  In formation that is the steady state: kinematics.py's
line-of-sight rate |lam'| = |v_F cos phi - v_L cos delta| / rho is zero.

*How much a sweep tells.*  Perturb the true distance at time 0 by d rho along the LOS unit
vector u_0, with the same inputs: the relative position becomes d(t) + d rho u_0 (the
velocities do not change), so the bearing changes by

    d phi(t) / d rho(0) = sin(lam(0) - lam(t)) / rho(t)                 (:func:`range_sensitivity`)

exactly to first order (the follower's heading is unaffected).  With bearing noise variance
h, N measurements carry the Fisher information J = sum_k sin^2(lam_0 - lam_k) / (rho^2 h)
about rho(0) (the quantity Hammel et al., "Optimal observer motion for localization with
bearing measurements", Comput. Math. Appl. 18(1-3), 1989, maximise): the LOS has to *sweep*,
and sigma_rho >= rho sqrt(h) / (A_lam sqrt(N / 2)) for a sinusoidal sweep of amplitude A_lam.

*When to excite.*  Not on the filter's own sigma_rho: a bearing-only filter that started far
from the truth is typically overconfident (the classic failure of Cartesian bearing-only
filters, Aidala & Hammel, "Utilization of modified polar coordinates for bearings-only
tracking", IEEE Trans. Automat. Contr. 28(3), 1983); in the paper scenario R3's UKF reports
sigma_rho = 0.05 m with a 0.2 m error.  Instead the follower bounds what its bearings of the
last W seconds *can* say about rho, from the sweep alone: with the LOS angles lam_k (own
odometry heading + phi_hat), the information is at most S / (rho^2 h) with
S = min_mu sum sin^2(lam_k - mu) (:func:`sweep_bound`, the bound of the formula above with the
best reference angle).  That bound is large exactly when the LOS rate has stayed low (a
parallel, straight formation: S ~ 0).

*The excitation.*  While the bound exceeds ``sigma_on``, the follower adds a persistently
exciting offset a(t) = A sin(2 pi (t - t0) / T) to its bearing setpoint (fed forward with its
rate, control.py); once it falls below ``sigma_off`` it finishes the current period, so the
offset returns to 0 (bounded: |a| <= A).  How the
offset becomes a LOS sweep: for a straight leader, rho = rho_d and phi = phi_d + a(t), the
kinematics give delta' = -v_L sin(alpha) / (rho sin phi) with alpha = phi - delta, so to first
order the leader-frame bearing delta follows phi through a first-order low pass with corner
p = v_L / (rho_d |sin phi_d|) (:func:`sweep_gain`): A_lam = A p / sqrt(p^2 + Omega^2),
Omega = 2 pi / T.  Its cost is on the bearing formation error only: rms(phi - phi_d) grows
by A / sqrt(2) while it runs; rho keeps tracking rho_d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flowform import fpmath as fm


def range_sensitivity(los_start, los_now, rho_now):
    """d phi(t) / d rho(0) = sin(lam(0) - lam(t)) / rho(t) (module docstring); elementwise."""
    return fm.sin(np.subtract(los_start, los_now)) / np.asarray(rho_now, dtype=float)


def sweep_gain(leader_speed: float, distance: float, bearing: float, period: float) -> float:
    """A_lam / A for a straight leader: the first-order low pass p / sqrt(p^2 + Omega^2),
    p = v_L / (rho_d |sin phi_d|) (module docstring)."""
    p = leader_speed / (distance * abs(fm.sin(bearing)))
    omega = 2.0 * math.pi / period
    return p / fm.hypot(p, omega)


def sweep_bound(los: np.ndarray, rho: float, bearing_noise_var: float) -> float:
    """The Cramer-Rao bound on rho from bearings at line-of-sight angles ``los`` (rad, any common
    offset) taken at range ~rho: rho sqrt(h) / sqrt(S), S = min over mu of sum sin^2(lam_k - mu)
    = N/2 - |sum exp(2 i lam_k)| / 2 (module docstring; inf when the LOS did not turn)."""
    los = np.asarray(los, dtype=float)
    spread = 0.5 * (len(los) - fm.hypot(float(np.sum(fm.cos(2.0 * los))), float(np.sum(fm.sin(2.0 * los)))))
    return float(rho * math.sqrt(bearing_noise_var) / math.sqrt(spread)) if spread > 1e-12 else math.inf


@dataclass(frozen=True)
class ExcitationParams:
    """The scenario's ``formation.excitation``: amplitude A (rad) and period T (s) of the
    bearing offset; the window W (s) of the sweep bound; the bound (m) above which it starts
    and below which it stops."""

    enabled: bool = False
    amplitude: float = 0.25
    period: float = 6.0
    window: float = 10.0
    sigma_on: float = 0.06
    sigma_off: float = 0.03


class SweepWindow:
    """The follower's line-of-sight angles of the last W seconds, lam = theta_hat + pi/2 + phi_hat
    with theta_hat its own heading integrated from the commands it applied (odometry: the
    unknown start heading is a common offset, which the bound ignores), kept as running sums
    of exp(2 i lam) so that the bound costs O(1) per tick."""

    def __init__(self, length: int) -> None:
        self.values = np.zeros(length, dtype=complex)
        self.count = 0
        self.total = 0j

    def push(self, los: float) -> None:
        z = complex(fm.cos(2.0 * los), fm.sin(2.0 * los))
        slot = self.count % len(self.values)
        if self.count >= len(self.values):
            self.total -= self.values[slot]
        self.values[slot] = z
        self.total += z
        self.count += 1

    def bound(self, rho: float, bearing_noise_var: float) -> float:
        """:func:`sweep_bound` of the angles in the window (those so far while it fills)."""
        n = min(self.count, len(self.values))
        spread = 0.5 * (n - abs(self.total))
        return rho * math.sqrt(bearing_noise_var) / math.sqrt(spread) if spread > 1e-12 else math.inf


class BearingExcitation:
    """The offset's state machine for one follower (module docstring)."""

    def __init__(self, params: ExcitationParams, tc: float, bearing_noise_var: float) -> None:
        self.params = params
        self.tc = tc
        self.noise = bearing_noise_var
        self.window = SweepWindow(max(1, round(params.window / tc)))
        self.heading = 0.0                     # theta_hat, integrated from the applied commands
        self.started: float | None = None      # start of the running excitation
        self.stop_after: int | None = None     # periods after which it stops
        self.bound = math.inf

    @property
    def active(self) -> bool:
        return self.started is not None

    def offset(self, t: float, rho: float, phi: float, last_omega: float) -> tuple[float, float]:
        """(a(t), a'(t)) to add to phi_d and its rate at time t, given the estimate (rho, phi)
        and the turn rate applied over the last tick."""
        p = self.params
        if not p.enabled:
            return 0.0, 0.0
        self.heading += self.tc * last_omega
        self.window.push(self.heading + phi)
        self.bound = min(self.window.bound(rho, self.noise), 1e9)
        if self.started is None:
            if self.bound <= p.sigma_on:
                return 0.0, 0.0
            self.started, self.stop_after = t, None
        phase = (t - self.started) / p.period
        if self.stop_after is None and self.bound < p.sigma_off:
            self.stop_after = math.floor(phase) + 1  # finish this period: the offset ends at 0
        if self.stop_after is not None and phase >= self.stop_after - 1e-9:
            self.started = None
            return 0.0, 0.0
        w = 2.0 * math.pi / p.period
        return p.amplitude * fm.sin(w * (t - self.started)), p.amplitude * w * fm.cos(w * (t - self.started))
