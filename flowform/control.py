"""Input-output feedback-linearising formation control (paper 2.3.2.2, Eq. 20-23).

Outputs s_r = (rho, phi) obey s_r' = A(s) U_L + B(s) U_F (kinematics.py, whose
:func:`~flowform.kinematics.leader_drift` gives A(s) U_L).  Choosing

    U_F = B(s)^-1 (C - A(s) U_L),   C = -K (s_r - s_r_d),   K = diag(k1, k2)     (Eq. 21-22)

gives s_r' - s_r_d' = -K (s_r - s_r_d): the distance error decays as exp(-k1 t) and the
bearing error as exp(-k2 t) (Eq. 23), as long as no command saturates.  Explicitly
(det B = -sin phi):

    v_F     = (C_1 - A_1 U_L) / sin(phi)
    omega_F = cos(phi) v_F / rho - (C_2 - A_2 U_L)

Guards:
* the bearing error is wrapped, so the follower turns the short way;
* near the singularity sin(phi) = 0 (leader abeam) |sin phi| is held at ``min_bearing_sine``
  with its sign, so commands stay bounded; desired bearings there are refused when the
  scenario is loaded;
* rho below ``RHO_MIN`` is clamped; commands are clipped to +-max_speed / +-max_turn_rate.
"""

from __future__ import annotations

import math

from flowform.conventions import wrap
from flowform.estimator import RHO_MIN
from flowform.kinematics import leader_drift


def formation_command(state: tuple[float, float, float], leader_input: tuple[float, float],
                      desired: tuple[float, float], gains: tuple[float, float],
                      max_speed: float, max_turn_rate: float,
                      min_bearing_sine: float) -> tuple[float, float]:
    """(v, omega) of the follower for relative state ``state`` = (rho, phi, alpha).

    Args:
        state: (estimated) relative state.
        leader_input: the leader's (v, omega).
        desired: (rho_d, phi_d).
        gains: (k1, k2).
    """
    rho, phi, alpha = state
    rho = max(rho, RHO_MIN)
    c1 = -gains[0] * (rho - desired[0])
    c2 = -gains[1] * wrap(phi - desired[1])
    a1, a2 = leader_drift((rho, phi, alpha), leader_input)
    r1, r2 = c1 - a1, c2 - a2  # C - A(s) U_L
    sin_phi = math.sin(phi)
    if abs(sin_phi) < min_bearing_sine:
        sin_phi = math.copysign(min_bearing_sine, sin_phi)
    v = r1 / sin_phi
    omega = math.cos(phi) * v / rho - r2
    return (min(max(v, -max_speed), max_speed), min(max(omega, -max_turn_rate), max_turn_rate))
