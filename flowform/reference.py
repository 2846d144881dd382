"""Formation transformations: the reference each follower tracks when its desired
(rho_d, phi_d) changes during a run.

A change never jumps: from the reference's value at the change time t0 it moves to the new
setpoint along a quintic (minimum-jerk) blend over ``formation.transition_time`` T,

    r(t) = r0 + (r1 - r0) s(tau),   s = 10 tau^3 - 15 tau^4 + 6 tau^5,   tau = (t - t0) / T,

with the bearing taking the short way round (wrap(phi1 - phi0)).  s has zero slope and
curvature at both ends, so the reference and its rate are continuous, and its peak rate is
1.875 |r1 - r0| / T.  The controller feeds the rate forward (control.py), so an unsaturated
follower tracks the reference exactly.  Both setpoints of a follower lie on the same side of
the abeam line (scenario.setpoint_problem), and so does the short arc between them: the
reference never crosses the controller's singular set.
"""

from __future__ import annotations

from flowform.conventions import wrap


def blend(tau: float) -> tuple[float, float]:
    """(s(tau), ds/dtau) of the quintic blend, clamped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2)


class SetpointReference:
    """One follower's (rho_d, phi_d) reference and its rate."""

    def __init__(self, distance: float, bearing: float, transition_time: float) -> None:
        self.duration = transition_time
        self.start = (distance, bearing)
        self.target = (distance, bearing)
        self.t0 = 0.0

    def change(self, t: float, distance: float, bearing: float) -> None:
        """Move to a new setpoint from time ``t`` on, starting where the reference is at t."""
        rho, phi, _, _ = self.at(t)
        self.start, self.target, self.t0 = (rho, phi), (distance, bearing), t

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(rho_d, phi_d, rho_d', phi_d') at time t."""
        s, ds = blend((t - self.t0) / self.duration)
        d_rho = self.target[0] - self.start[0]
        d_phi = wrap(self.target[1] - self.start[1])
        rate = ds / self.duration
        return (self.start[0] + s * d_rho, wrap(self.start[1] + s * d_phi), rate * d_rho, rate * d_phi)
