"""Artificial potential field (APF) planner: the baseline the panel method is compared with.

The leader descends a potential U = U_att + sum_k U_rep,k (Khatib 1986, "Real-time obstacle
avoidance for manipulators and mobile robots", IJRR 5(1)), with the same goal, the same
inflated obstacle bodies (``Scenario.obstacles()``, each ``boundary`` polygon) and the same
unicycle tracking law as the panel leader (navigation.py), so that a run differs from a panel
run only in the field the leader follows.

Attraction (quadratic near the goal, conic beyond d*, so its pull is bounded far away;
Choset et al. 2005, "Principles of Robot Motion", Sec. 4.3)::

    U_att = 1/2 k_att |p - g|^2                      |p - g| <= d*
          = d* k_att |p - g| - 1/2 k_att d*^2        otherwise
    F_att = -grad U_att = -k_att (p - g)   or   -d* k_att (p - g) / |p - g|

Repulsion from body k, rho_k(p) the distance from p to its inflated boundary polygon
(Khatib's FIRAS function)::

    U_rep,k = 1/2 eta (1/rho_k - 1/rho_0)^2          rho_k <= rho_0,   else 0
    F_rep,k = eta (1/rho_k - 1/rho_0) / rho_k^2 * grad rho_k

grad rho_k is the unit vector from the nearest boundary point to p (reversed inside the
polygon, where rho_k is floored at ``RHO_FLOOR`` so the push outwards stays finite).

Parameters (``leader.apf``, defaults in ``scenario.APF_DEFAULTS``): ``attractive_gain`` k_att
= 0.2 1/s, ``attractive_range`` d* = 5 m, ``repulsive_gain`` eta = 2 m^3/s, ``influence``
rho_0 = 4 m.  So the conic pull d* k_att is 1 m/s, the leader's max speed, and a body's push
equals it at rho = 1.1 m from its inflated boundary (2.2 m + 1.1 m from the true outline with
the random fields' robot radius and safety margin).

The velocity the leader tracks is V = F = -grad U: theta_d = atan2(F_y, F_x),
v = min(|F|, max_speed) cos e, exactly the panel leader's law with V replaced by F.

**Local minima.**  Gradient descent can stop where F_att + sum F_rep = 0 away from the goal
(Koren and Borenstein 1991, "Potential field methods and their inherent limitations for
mobile robot navigation", ICRA).  A unicycle does not come to rest there exactly: it creeps,
turns and oscillates about the point.  The leader therefore watches its own progress: when it
has moved less than ``stall_distance`` in the last ``stall_time`` seconds, it runs a
point-mass gradient descent p <- p + h F(p) from where it is.  Only when that descent
converges (|F| < ``MINIMUM_FORCE``) at a point outside the capture radius is the run ended as
``local_minimum``: the leader is in the basin of a minimum of U that is not the goal (the
descent takes Armijo steps, so it converges instead of oscillating; :func:`descend`).  A stall
that the descent does not confirm goes on (and ends by time-out, if ever).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flowform import fpmath
from flowform.geometry import inside_polygon
from flowform.navigation import LeaderCommand, Status, track

if TYPE_CHECKING:
    from flowform.obstacles import Obstacle
    from flowform.scenario import Scenario

#: Distance floor (m) inside a body, where rho would be <= 0.
RHO_FLOOR = 0.05
#: |F| (m/s) below which the confirming descent has converged to a critical point of U.
MINIMUM_FORCE = 1e-3
#: Step (s) and length of the confirming descent, and the longest path it may take (m).
DESCENT_STEP, DESCENT_STEPS = 0.2, 3000


@dataclass(frozen=True)
class ApfParams:
    """``leader.apf`` (defaults in scenario.APF_DEFAULTS): k_att (1/s), d* (m), eta (m^3/s),
    rho_0 (m), and the stall detector's window (s) and distance (m)."""

    attractive_gain: float
    attractive_range: float
    repulsive_gain: float
    influence: float
    stall_time: float
    stall_distance: float


class PotentialField:
    """F(p) = -grad U(p) for a goal and closed body polygons (module docstring).

    ``velocity`` has the signature of :meth:`flowform.panel.PanelField.velocity` ((2,) or
    (M, 2) points), so the plan's tracer and the figures treat both fields alike.
    """

    def __init__(self, goal: Sequence[float], bodies: Sequence[np.ndarray], params: ApfParams) -> None:
        self.goal = np.asarray(goal, dtype=float)
        self.params = params
        self.bodies = [np.asarray(b, dtype=float) for b in bodies]
        rings = [b[:-1] if len(b) > 1 and np.allclose(b[0], b[-1]) else b for b in self.bodies]
        self._starts = rings
        self._ends = [np.roll(r, -1, axis=0) for r in rings]
        # the field has no linear system: report it as an empty panel system (cond 1, no strengths)
        self.condition_number = 1.0
        self.strengths = np.zeros(0)

    def moved(self, offsets: Sequence[Sequence[float]], velocities: Sequence[Sequence[float]]) -> PotentialField:
        """The field with body k shifted by ``offsets[k]`` (moving obstacles; the potential
        is static, so body velocities do not enter it)."""
        del velocities
        return PotentialField(self.goal, [b + np.asarray(o) for b, o in zip(self.bodies, offsets, strict=True)],
                              self.params)

    def potential(self, points: np.ndarray) -> np.ndarray:
        """U at (M, 2) points (m^2/s: F = -grad U is a velocity)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        prm = self.params
        dist = fpmath.hypot(p[:, 0] - self.goal[0], p[:, 1] - self.goal[1])
        d_star, k = prm.attractive_range, prm.attractive_gain
        u = np.where(dist <= d_star, 0.5 * k * (dist * dist), d_star * k * dist - 0.5 * k * (d_star * d_star))
        for starts, ends in zip(self._starts, self._ends, strict=True):
            rho = np.maximum(_distance_and_normal(p, starts, ends)[0], RHO_FLOOR)
            excess = 1.0 / rho - 1.0 / prm.influence
            u = u + np.where(rho <= prm.influence, 0.5 * prm.repulsive_gain * (excess * excess), 0.0)
        return u

    def velocity(self, points: np.ndarray) -> np.ndarray:
        """-grad U at (2,) or (M, 2) points."""
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        prm = self.params
        to_goal = self.goal - p
        dist = fpmath.hypot(to_goal[:, 0], to_goal[:, 1])
        scale = np.where(dist <= prm.attractive_range, prm.attractive_gain,
                         prm.attractive_gain * prm.attractive_range / np.maximum(dist, 1e-12))
        force = scale[:, None] * to_goal
        for starts, ends in zip(self._starts, self._ends, strict=True):
            rho, away = _distance_and_normal(p, starts, ends)
            near = rho <= prm.influence
            if not np.any(near):
                continue
            r = np.maximum(rho[near], RHO_FLOOR)
            push = prm.repulsive_gain * (1.0 / r - 1.0 / prm.influence) / (r * r)
            force[near] += push[:, None] * away[near]
        return force[0] if single else force


def potential_field(scenario: Scenario, obstacles: list[Obstacle] | None = None) -> PotentialField:
    """The scenario leader's potential: its goal, ``leader.apf`` and the inflated bodies
    (``obstacles``: the scenario's own, already built)."""
    lead = scenario.leader
    bodies = scenario.obstacles() if obstacles is None else obstacles
    return PotentialField(lead["goal"], [b.boundary for b in bodies], ApfParams(**lead["apf"]))


def _distance_and_normal(p: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) signed distance from points to a closed polygon (negative inside) and (M, 2) the
    unit gradient of that distance (pointing away from the body)."""
    d = ends - starts
    len2 = np.maximum(np.sum(d * d, axis=1), 1e-300)
    rel = p[:, None, :] - starts[None, :, :]
    t = np.clip(np.sum(rel * d, axis=2) / len2, 0.0, 1.0)
    gap = rel - t[..., None] * d                     # nearest point on each edge -> p
    dist = fpmath.hypot(gap[..., 0], gap[..., 1])
    k = np.argmin(dist, axis=1)
    rows = np.arange(len(p))
    rho, vec = dist[rows, k], gap[rows, k]
    inside = inside_polygon(p, starts)
    unit = vec / np.maximum(rho, 1e-12)[:, None]
    return np.where(inside, -rho, rho), np.where(inside[:, None], -unit, unit)


def _length(x: float, y: float) -> float:
    """sqrt(x^2 + y^2) of two numbers, a float (fpmath.hypot)."""
    return fpmath.hypot(float(x), float(y))


def descend(field: PotentialField, start: np.ndarray, capture_radius: float, max_speed: float,
            step: float = DESCENT_STEP, steps: int = DESCENT_STEPS) -> tuple[np.ndarray, bool]:
    """Point-mass gradient descent on U from ``start``: steps p <- p + t d along d = F(p) with
    |d| clipped to ``max_speed``, t = ``step`` halved until U decreases enough (Armijo), so the
    descent cannot oscillate across a stiff repulsion.  Returns the (K, 2) path and whether it
    ended at a local minimum outside the goal's capture radius: |F| < ``MINIMUM_FORCE``, or no
    step of at least 1 um lowers U (a minimum on a kink of U, where the nearest boundary point
    of a concave body switches sides)."""
    p = np.asarray(start, dtype=float)[:2].copy()
    path = [p.copy()]
    for _ in range(steps):
        if _length(p[0] - field.goal[0], p[1] - field.goal[1]) <= capture_radius:
            return np.array(path), False
        f = field.velocity(p)
        speed = _length(f[0], f[1])
        if speed < MINIMUM_FORCE:
            return np.array(path), True
        d = f * (min(speed, max_speed) / speed)
        u0, slope = float(field.potential(p)[0]), float(d[0] * f[0] + d[1] * f[1])
        t = step
        while t * _length(d[0], d[1]) >= 1e-6:
            q = p + t * d
            if float(field.potential(q)[0]) <= u0 - 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            return np.array(path), True
        p = q
        path.append(p.copy())
    return np.array(path), False


class ApfController:
    """The panel leader's tracking law (navigation.LeaderController) on F = -grad U, plus the
    stall detector of the module docstring."""

    def __init__(self, leader: dict, tc: float, field: PotentialField) -> None:
        self.field = field
        self.goal = np.array(leader["goal"], dtype=float)
        self.max_speed = leader["max_speed"]
        self.max_turn_rate = leader["max_turn_rate"]
        self.heading_gain = leader["heading_gain"]
        self.capture_radius = leader["capture_radius"]
        self.window = max(1, round(field.params.stall_time / tc))
        self.history: deque[tuple[float, float]] = deque(maxlen=self.window + 1)

    def command(self, pose: np.ndarray, field: PotentialField | None = None) -> LeaderCommand:
        x, y, theta = pose
        if _length(x - self.goal[0], y - self.goal[1]) <= self.capture_radius:
            return LeaderCommand(0.0, 0.0, Status.ARRIVED, 0.0)
        here = field or self.field
        u, w = here.velocity(np.array([x, y]))
        speed = _length(u, w)
        self.history.append((float(x), float(y)))
        if self._stalled(here, x, y):
            return LeaderCommand(0.0, 0.0, Status.LOCAL_MINIMUM, speed)
        v, omega = track(u, w, speed, theta, self.heading_gain, self.max_turn_rate, self.max_speed)
        return LeaderCommand(v, omega, Status.RUNNING, speed)

    def _stalled(self, field: PotentialField, x: float, y: float) -> bool:
        """Moved less than stall_distance over the window, and a descent from here confirms a
        minimum that is not the goal (checked once per window)."""
        if len(self.history) <= self.window:
            return False
        x0, y0 = self.history[0]
        if _length(x - x0, y - y0) >= self.field.params.stall_distance:
            return False
        self.history.clear()  # the next check is a whole window later
        self.history.append((x, y))
        return descend(field, np.array([x, y]), self.capture_radius, self.max_speed)[1]


def plan_path(field: PotentialField, start: np.ndarray, capture_radius: float, max_speed: float) -> np.ndarray:
    """The leader's planned path: the point-mass descent from the start (at most 2 km)."""
    return descend(field, start, capture_radius, max_speed, step=0.25, steps=8000)[0]
