"""Input-output feedback-linearising formation control (paper 2.3.2.2, Eq. 20-23), and the
transient that keeps its commands smooth where the paper's law is singular.

Outputs s_r = (rho, phi) obey s_r' = A(s) U_L + B(s) U_F (kinematics.py, whose
:func:`~flowform.kinematics.leader_drift` gives A(s) U_L).  Choosing

    U_F = B(s)^-1 (C - A(s) U_L),   C = s_d' - K (s_r - s_r_d),   K = diag(k1, k2)   (Eq. 21-22)

gives s_r' - s_r_d' = -K (s_r - s_r_d): the distance error decays as exp(-k1 t) and the
bearing error as exp(-k2 t) (Eq. 23), as long as no command saturates.  The feed-forward
s_d' (zero in the paper, whose setpoints are constant) lets the follower track moving
setpoints exactly: a formation transformation (reference.py) and the bearing excitation
(excitation.py).  Explicitly (det B = -sin phi):

    v_F     = (C_1 - A_1 U_L) / sin(phi)
    omega_F = cos(phi) v_F / rho - (C_2 - A_2 U_L)

The paper's law (:func:`formation_command`) guards the singularity sin(phi) = 0 (leader
abeam) by holding |sin phi| at ``min_bearing_sine`` *with its sign*, and clips the commands.
Where the follower must turn round (it starts ahead of its leader, so phi has to cross 0 or
pi), the estimated sin(phi) flips sign with the measurement noise and v flips between +-max:
the paper scenario's R3 changes the sign of v 55 times in 4 s.

**The transient** (:class:`SmoothFormationControl`; the paper is silent, derived here).
Let sigma = sign(sin phi_d): the desired bearing lies in one open half of the circle, the one
with sigma sin(phi) > 0 (leader ahead for sigma < 0).  The law has two modes with hysteresis
on s = sigma sin(phi_hat):

* **track** (s >= s_enter): the law above with sin(phi) replaced by
  sigma * max(s, min_bearing_sine), i.e. with the *sign of the desired half*, never that of a
  noisy estimate: v stays continuous in phi_hat on the whole half;
* **turn** (entered when s < s_enter, left when s >= s_exit = min(exit_sine, sigma sin phi_d)):
  the leader is abeam or in the wrong half.  The follower stops (v = 0) and turns in place at
  omega = d w_t toward the desired bearing; the direction d = sign(wrap(phi_hat - phi_d)) is
  chosen on entry and kept, so that noise near phi - phi_d = +-pi cannot make it dither.

In **track**, a follower behind its leader (sigma < 0) that is too far (rho_hat >= rho_d) never
backs away: where the law asks v < 0 (the leader approaching sideways just after the turn) it
gets v = 0, and omega is computed for the v applied.  The bearing loop is unaffected (omega =
cos(phi) v / rho - (C_2 - A_2 U_L) cancels the bearing dynamics for *any* v), and rho' =
C_1 + (v - v_law) sin(phi) < C_1 = -k1 (rho - rho_d): the distance error shrinks at least as
fast as the law's until rho reaches rho_d, where the clamp lets go.  And the direction of
travel has hysteresis: the follower reverses only when the law asks for more than
``reverse_speed`` backwards (and drives forward again only past +``reverse_speed``), standing
in between, so that near-zero speeds with noise (a cascade starting from rest) do not flip the
sign of v.  Inside the band the distance loop is open: with a leader at rest the distance can
stay off by up to reverse_speed / k1 (1 m at the defaults, in practice a few cm); with the
leader moving the law's v is far from the band and the loop is exactly Eq. 23 again.

Commands then pass a C^1 saturation (:func:`smooth_saturation`: identity up to ``knee`` of
the bound, a tanh knee above) and a slew limit (:func:`slew`: |dv/dt| <= a_max,
|domega/dt| <= alpha_max, the robot's acceleration limits), so that every command is
continuous in time, including at a mode switch.

*Why it converges.*  (i) In **turn**, phi' = lam' - omega with the line-of-sight rate
|lam'| = |v_F cos phi - v_L cos delta| / rho <= v_L / rho (v_F = 0).  Once omega has slewed to
d w_t (in w_t / alpha_max s), the error e = wrap(phi - phi_d) moves toward 0 at a rate of at
least w_t - v_L / rho > 0 whenever rho > v_L / w_t (0.4 m for v_L = 1 m/s, w_t = 2.5 rad/s),
so the half circle (length pi) is crossed and s >= s_exit reached within
pi / (w_t - v_L / rho) + w_t / alpha_max seconds.  s_exit <= sigma sin phi_d guarantees it is
reached before e = 0.  (ii) In **track**, unsaturated, e' = -k2 e, so phi moves monotonically
along the arc to phi_d; sigma sin is concave on the good half, so along that arc
s >= min(s(t_exit), sigma sin phi_d) >= s_exit > s_enter: the loop never re-enters **turn**,
and the exponential convergence of Eq. 23 holds from then on.  An estimation error
|phi_hat - phi| < s_exit - s_enter (sin is 1-Lipschitz) cannot cause a switch either: that is
the hysteresis band.  (iii) The saturation is the identity below ``knee`` of the bound and the
slew limit is inactive while the commands change slower than the acceleration limits, so
within both the closed loop is exactly Eq. 23.  With v = 0 in **turn** the speed never
reverses there: v changes sign only if the linearising law itself asks to back up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowform import fpmath as fm
from flowform.conventions import wrap
from flowform.estimator import RHO_MIN
from flowform.kinematics import leader_drift


def formation_command(state, leader_input, desired, gains: tuple[float, float], max_speed: float,
                      max_turn_rate: float, min_bearing_sine: float):
    """The paper's (v, omega) of the follower for relative state ``state`` = (rho, phi, alpha).

    Works elementwise on arrays of states (``state`` = (rho, phi, alpha) arrays, the others
    broadcastable to them; floats for floats).

    Args:
        state: (estimated) relative state.
        leader_input: the leader's (v, omega).
        desired: (rho_d, phi_d).
        gains: (k1, k2).
    """
    rho, phi, alpha = (np.asarray(c, dtype=float) for c in state)
    rho = np.maximum(rho, RHO_MIN)
    c1 = -gains[0] * (rho - desired[0])
    c2 = -gains[1] * wrap(phi - desired[1])
    a1, a2 = leader_drift((rho, phi, alpha), leader_input)
    r1, r2 = c1 - a1, c2 - a2  # C - A(s) U_L
    sin_phi = fm.sin(phi)
    sin_phi = np.where(np.abs(sin_phi) < min_bearing_sine, np.copysign(min_bearing_sine, sin_phi), sin_phi)
    v = r1 / sin_phi
    omega = fm.cos(phi) * v / rho - r2
    v = np.minimum(np.maximum(v, -max_speed), max_speed)
    omega = np.minimum(np.maximum(omega, -max_turn_rate), max_turn_rate)
    return (float(v), float(omega)) if v.ndim == 0 else (v, omega)


def linearising_command(state, leader_input: tuple[float, float], desired, desired_rate, gains: tuple[float, float],
                        side, min_bearing_sine: float):
    """Unsaturated (v, omega) of Eq. 21-22 with the feed-forward ``desired_rate`` = (rho_d',
    phi_d') and sin(phi) taken on the desired half ``side`` = sigma = +-1 (module docstring).

    Works elementwise on arrays of states (``state`` = (rho, phi, alpha) arrays, ``desired``,
    ``desired_rate`` and ``side`` broadcastable to them)."""
    rho, phi, alpha = (np.asarray(c, dtype=float) for c in state)
    rho = np.maximum(rho, RHO_MIN)
    c1 = desired_rate[0] - gains[0] * (rho - desired[0])
    c2 = desired_rate[1] - gains[1] * wrap(phi - desired[1])
    v_l = leader_input[0]
    delta = phi - alpha
    r1 = c1 + v_l * fm.sin(delta)            # C_1 - A_1 U_L
    r2 = c2 + v_l * fm.cos(delta) / rho      # C_2 - A_2 U_L
    sin_eff = side * np.maximum(side * fm.sin(phi), min_bearing_sine)
    v = r1 / sin_eff
    omega = fm.cos(phi) * v / rho - r2
    return v, omega


def smooth_saturation(x, bound: float, knee: float = 0.8):
    """C^1 saturation to (-bound, bound): the identity for |x| <= knee * bound, above it
    knee*b + (1-knee)*b * tanh((|x| - knee*b) / ((1-knee)*b)) with x's sign (slope 1 at the knee,
    tending to the bound).  Elementwise on arrays."""
    x = np.asarray(x, dtype=float)
    start, room = knee * bound, (1.0 - knee) * bound
    over = np.abs(x) - start
    out = np.where(over > 0.0, np.sign(x) * (start + room * fm.tanh(np.maximum(over, 0.0) / room)), x)
    return float(out) if out.ndim == 0 else out


def slew(previous, target, max_step):
    """``target`` moved at most ``max_step`` from ``previous`` (elementwise): a rate limit."""
    out = np.clip(target, np.subtract(previous, max_step), np.add(previous, max_step))
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class TransientParams:
    """The scenario's ``formation.transient`` (module docstring): hysteresis thresholds on
    sigma sin(phi_hat), the turn rate w_t (rad/s), the acceleration limits a_max (m/s^2) and
    alpha_max (rad/s^2), the saturation's knee (share of the bound), and the speed (m/s) the
    law must ask for before the direction of travel changes."""

    enter_sine: float = 0.05
    exit_sine: float = 0.5
    turn_rate: float = 2.5
    max_acceleration: float = 2.0
    max_angular_acceleration: float = 6.0
    knee: float = 0.8
    reverse_speed: float = 0.15


TURN, TRACK = "turn", "track"
#: SmoothFormationControl.mode (None, TURN, TRACK) as the small integers the batch keeps per
#: follower (batched_control.py, control_kernel.py).
MODE_CODES = {None: 0, TURN: 1, TRACK: 2}


class SmoothFormationControl:
    """The feedback-linearising law with the turning transient, smooth saturation and slew
    limits (module docstring).  Holds the mode and its turn direction; one per follower."""

    def __init__(self, gains: tuple[float, float], max_speed: float, max_turn_rate: float,
                 min_bearing_sine: float, params: TransientParams, tc: float) -> None:
        self.gains = gains
        self.bounds = (max_speed, max_turn_rate)
        self.min_bearing_sine = min_bearing_sine
        self.params = params
        self.steps = (params.max_acceleration * tc, params.max_angular_acceleration * tc)
        self.mode: str | None = None  # decided on the first command
        self.direction = 1.0
        self.reversing = False  # the direction of travel (hysteresis on the sign of v)

    def command(self, state: tuple[float, float, float], leader_input: tuple[float, float],
                desired: tuple[float, float], desired_rate: tuple[float, float],
                previous: tuple[float, float]) -> tuple[float, float]:
        """(v, omega) for the estimate ``state``; ``previous``: the command applied last tick."""
        p = self.params
        side = 1.0 if fm.sin(desired[1]) > 0.0 else -1.0
        s = side * fm.sin(state[1])
        exit_sine = min(p.exit_sine, side * fm.sin(desired[1]))
        if self.mode is None:
            self.mode = TRACK if s >= p.enter_sine else TURN
            self.direction = _turn_direction(state[1], desired[1])
        elif self.mode == TRACK and s < p.enter_sine:
            self.mode, self.direction = TURN, _turn_direction(state[1], desired[1])
        elif self.mode == TURN and s >= exit_sine:
            self.mode = TRACK
        if self.mode == TURN:
            v, omega = 0.0, self.direction * p.turn_rate
            self.reversing = False
        else:
            v, omega = linearising_command(state, leader_input, desired, desired_rate, self.gains, side,
                                           self.min_bearing_sine)
            rho = max(state[0], RHO_MIN)
            if side < 0.0 and state[0] >= desired[0] and v < 0.0:
                # too far behind a leader ahead: never back away; omega for the applied v (below)
                v, omega = 0.0, float(omega - fm.cos(state[1]) * v / rho)
            # direction of travel with hysteresis: reverse only past -reverse_speed, forward
            # again only past +reverse_speed; in between stand (omega for the v applied)
            if (self.reversing and v > p.reverse_speed) or (not self.reversing and v < -p.reverse_speed):
                self.reversing = not self.reversing
            if (v < 0.0) != self.reversing and v != 0.0:
                v, omega = 0.0, float(omega - fm.cos(state[1]) * v / rho)
        v = smooth_saturation(v, self.bounds[0], p.knee)
        omega = smooth_saturation(omega, self.bounds[1], p.knee)
        return slew(previous[0], v, self.steps[0]), slew(previous[1], omega, self.steps[1])


def _turn_direction(phi: float, phi_d: float) -> float:
    """+1 (turn left, phi decreasing) when phi is ahead of phi_d the short way, else -1."""
    return 1.0 if wrap(phi - phi_d) >= 0.0 else -1.0
