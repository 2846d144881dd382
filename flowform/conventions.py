"""Frames, angles and signs: the one place they are defined.

World frame
    x to the right, y up, metres; angles counter-clockwise from +x, radians.
    Every angle the code returns is wrapped to [-pi, pi) by :func:`wrap`.

Flow elements (paper Eq. 2-4)
    source of strength ``sigma >= 0`` at ``s``:  V = sigma / (2 pi) * (p - s) / |p - s|^2
    sink of strength ``mu >= 0`` at ``g``:       V = -mu / (2 pi) * (p - g) / |p - g|^2
    point vortex of strength ``gamma`` at ``q``:  V = gamma / (2 pi) * (dy, -dx) / r^2
        with (dx, dy) = p - q.  A positive ``gamma`` turns CLOCKWISE, as the paper's Eq. 4
        (the aerodynamic convention of Katz & Plotkin).  In complex form
        u - i v = i gamma / (2 pi (z - q)).

Panels
    A boundary is a polyline of nodes.  Panel j runs from node j to node j+1; its lumped
    vortex sits at 1/4 and its collocation point at 3/4 of its length, measured from node j.
    Its normal is the tangent turned by -90 degrees (to the right of the direction of travel),
    so closed boundaries are ordered counter-clockwise and their normals point outward.
    An open boundary (a flat plate, a wall) is ordered from the edge that meets the flow first.

Relative state of follower F to its leader L (paper Eq. 15, re-derived in kinematics.py)
    rho   = |p_L - p_F|                                       distance, m
    phi   = wrap(atan2(y_L - y_F, x_L - x_F) - theta_F - pi/2)  bearing of L seen from F,
            measured counter-clockwise from F's local +y axis (the paper's choice), so
            phi = -pi/2 (= 3 pi/2) means "straight ahead" and phi = -pi/4 (= 7 pi/4)
            "45 degrees to the front-left"
    alpha = wrap(theta_L - theta_F)                            relative heading
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi

#: Offset from the heading to the axis that bearings are measured from (local +y).
BEARING_REFERENCE = 0.5 * np.pi


def wrap(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or array of angles) to [-pi, pi): a - 2 pi floor((a + pi) / 2 pi).

    An angle already in [-pi, pi) comes back exactly as it is (the subtracted term is 0), one
    outside it within rounding of the interval.  (A floor, not a modulo: numpy's float modulo
    is five times slower, and ``(a + pi) % 2 pi - pi`` rounds even angles that need no wrap.)"""
    if isinstance(angle, (float, int)):  # the per-tick hot path: plain float arithmetic
        if not math.isfinite(angle):
            return math.nan  # as the array path gives (math.floor would raise)
        return angle - TWO_PI * math.floor((angle + math.pi) / TWO_PI)
    a = np.asarray(angle, dtype=float)
    wrapped = a - TWO_PI * np.floor((a + np.pi) / TWO_PI)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped
