"""Safety filter: a control-barrier-function (CBF) layer between a robot's nominal command and
its wheels, from body-frame proximity measurements only.

Every robot (leader and followers) measures, each tick, points o_k of obstacle outlines in its
own body frame (x forward, y left): the followers do not know their world pose.  A moving
obstacle's point may come with its velocity u_k (world velocity, expressed in the body frame);
``None`` means static points (u_k = 0).  Both are supported because the world knows the
obstacles' velocities while a plain range sensor does not: with velocities the filter brakes
for a crossing obstacle in time; without them a moving obstacle is safe only as far as the
margin covers its motion over the reaction time.

Look-ahead point (relative degree one)
    The robot's centre p = (x, y) does not depend on omega, so a barrier on |p - o| alone has
    relative degree two in omega.  The look-ahead point, fixed in the body frame at q,

        p_l = p + R(theta) q,   q = (l, l_y)          l: look-ahead, l_y: lateral offset, m

    moves with p_l' = v e + omega J R(theta) q (e = heading, J = rotation by +90 degrees); in
    the body frame p_l = q and p_l' = (v - l_y omega, l omega): both inputs act at once.
    The small l_y > 0 (a point a little to the left) breaks the head-on tie: an obstacle dead
    ahead would give n_ky = 0 below, nothing to turn the robot, and a stop in front of it.

Barrier (distance form)
    r_k = p_l - o_k = (l - o_kx, l_y - o_ky)   (body frame),   n_k = r_k / |r_k|
    h_k = |r_k| - D,                           D = R + d + |q|   R: robot radius, d: margin

    h_k >= 0  =>  |p - o_k| >= |p_l - o_k| - |p_l - p| >= D - |q| = R + d: the robot's disc
    clears the point by d.  Inner products do not depend on the frame, so with the body-frame
    velocity u_k of the point

        h_k' = n_k . (p_l' - o_k') = n_kx v + (l n_ky - l_y n_kx) omega - n_k . u_k.

    The distance form (rather than |r|^2 - D^2) makes gamma a plain rate: "the look-ahead point
    closes on o_k at most gamma times the gap", the same at every distance.

CBF condition, linear in U = (v, omega)
    h_k' + gamma h_k >= eps   <=>   a_k . U >= b_k,
    a_k = (n_kx, l n_ky - l_y n_kx),   b_k = n_k . u_k - gamma h_k + eps.

Discrete time (the world integrates with the Euler step of the tick tc, kinematics.step_pose)
    Over one tick at constant U, with delta = tc omega, the body-frame change of r_k is

        Delta r_k = tc (v - u_kx, -u_ky) + (R(delta) - I) q
                  = tc ((v - l_y omega, l omega) - u_k) + rho,   |rho| = |q| |e^{i delta} - 1 - i delta|
                                                                       <= |q| delta^2 / 2.

    |.| is convex, so |r + Delta r| >= |r| + n . Delta r exactly (the tangent plane bounds a
    convex function from below).  Hence

        h_k(t + tc) >= h_k + tc (a_k . U - n_k . u_k) - |q| (tc omega_max)^2 / 2.

    With eps = |q| tc omega_max^2 / 2 (``SafetyParams.discretisation_margin``) the condition
    above gives h_k(t + tc) >= (1 - gamma tc) h_k(t): with 0 < gamma tc < 1 (required), h_k >= 0
    holds at every tick of the sampled system, not only in continuous time.  This is exact for
    a point moving at constant velocity over the tick, and, when o_k is the outline's point
    nearest to p_l, for a convex outline (distance to a convex set is convex, its gradient
    is n_k) translating rigidly.  A non-convex outline is covered exactly by measuring one
    point per edge (each segment is convex; the minimum of the h's keeps the bound), see
    :func:`measure_obstacles` (``lookahead`` and ``per_edge``).

Quadratic program
    min (v - v_nom)^2 + w (omega - omega_nom)^2                  w: weight, (m/rad)^2
    s.t. a_k . U >= b_k (k = 1..K),   |v| <= v_max,   |omega| <= omega_max.

    The nominal command, clipped to the box, is returned unchanged (the same floats) when it
    already satisfies every a_k . U >= b_k: far from obstacles the filter is the identity.
    The default w = l^2 weighs the look-ahead point's velocity (v, l omega) isotropically (up
    to l_y), so a blocked robot slides its look-ahead point along the obstacle instead of just
    braking.

    Exact solver (2 unknowns, M = K + 4 half-planes).  Scale y = (v, sqrt(w) omega): the cost
    is |y - y_nom|^2, so the QP is the Euclidean projection of y_nom onto a convex polygon P.
    The minimiser y* is unique (strictly convex cost).  Let S be the constraints active at y*.
    KKT: y* - y_nom lies in the span of the normals of S, and y* lies on each of their lines,
    so y* is the projection of y_nom onto the affine set {g_i . y = c_i, i in S}: a line
    (rank 1, all of S on one line) or a point (rank 2, any two independent lines of S).  So y*
    is y_nom, the projection onto one line, or the crossing of two lines: at most
    1 + M + M (M - 1) / 2 candidates.  y* is among the feasible ones and has the lowest cost of
    all feasible points, so the cheapest feasible candidate is y*.  If none is feasible, P is
    empty: a non-empty P lies in the box, so it is bounded and has a vertex, and every vertex
    is a crossing of two lines.  (For one constraint this is the closed form: project onto its
    line, else onto a box edge along it or a corner.)

Infeasibility (boxed in, or already inside the margin)
    Fallback: stop and turn away, v = 0 and omega the turn rate in [-omega_max, omega_max] that
    maximises the smallest slack min_k (a_k . (0, omega) - b_k) (ties: closest to omega_nom),
    reported as ``infeasible``.  With v = 0 the centre p does not move, so the disc's clearance
    to static points is kept exactly whatever omega does; turning moves only p_l, away from
    the tightest constraint, so the QP can become feasible again.  Nothing is guaranteed for an
    obstacle that drives into a stopped robot.

Why the filter's feasibility is the usual case
    For static points U = (0, 0) satisfies every constraint with gamma h_k >= eps, so the QP is
    infeasible only when some h_k < eps / gamma (a millimetre or less with the defaults).

Sensing range
    In the box, a_k . U >= -(v_max + |q| omega_max); a static point with
    gamma h_k >= v_max + |q| omega_max + eps therefore never constrains the command.
    ``SafetyParams`` requires sensing_range >= D + (v_max + |q| omega_max + eps) / gamma, so the
    points the sensor cannot see could not have changed the command.  For moving obstacles
    add the closing speed |u| / gamma.

Limitations: the point-wise guarantee assumes each point's velocity is constant over a tick;
the stop fallback protects only against static obstacles; the look-ahead point makes the
filter conservative by up to 2 |q| straight ahead (the robot stops with clearance d + 2 |q|);
a QP filter keeps an equilibrium where the barrier's gradient does not turn the robot
(a_k2 = 0: an obstacle centred on the body-frame line through p_l at l_y, approached with a
nominal command that does not turn): l_y moves it off the natural head-on line, it does not
remove it; the nominal command must not insist on it (any turn, or noise, leaves it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from flowform import fpmath as fm
from flowform.geometry import outline_edges

#: Feasibility tolerance of the QP's candidates (rows are unit-scale: |n| = 1).
_FEASIBILITY_TOL = 1e-10


@dataclass(frozen=True)
class SafetyParams:
    """Parameters of the filter (symbols as in the module docstring)."""

    radius: float = 0.2             # R, robot disc, m
    margin: float = 0.1             # d, clearance kept beyond the disc, m
    lookahead: float = 0.1          # l, look-ahead distance, m
    lateral: float = 0.02           # l_y, look-ahead point's offset to the left, m (breaks head-on ties)
    gamma: float = 5.0              # gamma, barrier decay rate, 1/s
    tc: float = 0.01                # tc, tick of the Euler step, s
    sensing_range: float = 3.0      # m, from the measurement's reference point
    max_speed: float = 1.0          # v_max, m/s
    max_turn_rate: float = 1.5      # omega_max, rad/s
    weight: float | None = None     # w, (m/rad)^2; None: l^2 (isotropic in p_l')

    def __post_init__(self) -> None:
        for name in ("radius", "lookahead", "gamma", "tc", "sensing_range", "max_speed", "max_turn_rate"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SafetyParams.{name} must be > 0, got {getattr(self, name)}")
        if not math.isfinite(self.lateral):
            raise ValueError(f"SafetyParams.lateral must be finite, got {self.lateral}")
        if not self.margin >= 0.0:
            raise ValueError(f"SafetyParams.margin must be >= 0, got {self.margin}")
        if self.weight is not None and not self.weight > 0.0:
            raise ValueError(f"SafetyParams.weight must be > 0, got {self.weight}")
        if not self.gamma * self.tc < 1.0:
            raise ValueError(f"SafetyParams: gamma * tc must be < 1 for the sampled system, got "
                             f"{self.gamma * self.tc}")
        needed = self.keep_out + (self.max_speed + self.offset * self.max_turn_rate
                                  + self.discretisation_margin) / self.gamma
        if self.sensing_range < needed:
            raise ValueError(f"SafetyParams.sensing_range must be >= D + (v_max + |q| omega_max + eps) / gamma "
                             f"= {needed:.3f} m, got {self.sensing_range}")

    @property
    def lookahead_point(self) -> tuple[float, float]:
        """q = (l, l_y): p_l in the body frame (pass it to :func:`measure_obstacles`)."""
        return (self.lookahead, self.lateral)

    @property
    def offset(self) -> float:
        """|q| = |p_l - p|, m."""
        return fm.hypot(self.lookahead, self.lateral)

    @property
    def keep_out(self) -> float:
        """D = R + d + |q|: the radius around p_l that the barrier keeps clear."""
        return self.radius + self.margin + self.offset

    @property
    def discretisation_margin(self) -> float:
        """eps = |q| tc omega_max^2 / 2, m/s: bounds the Euler step's turning term."""
        return 0.5 * self.offset * self.tc * self.max_turn_rate * self.max_turn_rate

    @property
    def turn_weight(self) -> float:
        """w of the cost (v - v_nom)^2 + w (omega - omega_nom)^2."""
        return self.lookahead * self.lookahead if self.weight is None else self.weight


@dataclass(frozen=True, slots=True)
class SafetyResult:
    """The filtered command and what the filter did.

    ``min_distance`` is the clearance of the robot's disc to the nearest measured point,
    min_k |o_k| - R (inf with no points); ``active``: the command differs from the (clipped)
    nominal one; ``infeasible``: the QP had no solution and the stop fallback was used.
    """

    v: float
    omega: float
    active: bool
    min_distance: float
    infeasible: bool


def barrier_rows(points: np.ndarray, point_velocities: np.ndarray | None,
                 params: SafetyParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The constraints a_k . (v, omega) >= b_k and the barriers h_k of body-frame points.

    Returns (a (K, 2), b (K,), h (K,)) with a_k = (n_kx, l n_ky - l_y n_kx),
    b_k = n_k . u_k - gamma h_k + eps and h_k = |p_l - o_k| - D (module docstring).
    """
    o = np.asarray(points, dtype=float).reshape(-1, 2)
    look, lateral = params.lookahead, params.lateral
    rx, ry = look - o[:, 0], lateral - o[:, 1]
    dist = fm.hypot(rx, ry)
    # o_k exactly at p_l has no gradient there; push along the direction from o_k to the centre.
    if np.any(dist < 1e-12):
        at_pl = dist < 1e-12
        rx, ry = np.where(at_pl, -o[:, 0], rx), np.where(at_pl, -o[:, 1], ry)
    norm = np.maximum(fm.hypot(rx, ry), 1e-300)
    nx, ny = rx / norm, ry / norm
    h = dist - params.keep_out
    b = params.discretisation_margin - params.gamma * h
    if point_velocities is not None:
        u = np.asarray(point_velocities, dtype=float).reshape(-1, 2)
        b = b + nx * u[:, 0] + ny * u[:, 1]
    return np.stack([nx, look * ny - lateral * nx], axis=1), b, h


def safe_command(v_nom: float, omega_nom: float, points: np.ndarray, point_velocities: np.ndarray | None,
                 params: SafetyParams) -> SafetyResult:
    """The command closest to (v_nom, omega_nom) that keeps every measured point clear.

    Args:
        v_nom, omega_nom: the nominal command (m/s, rad/s).
        points: (K, 2) obstacle points o_k in the body frame (x forward, y left), m; K may be 0.
        point_velocities: (K, 2) their world velocities expressed in the body frame, m/s, or
            None for static points.
        params: the filter's parameters.
    """
    v_max, w_max = params.max_speed, params.max_turn_rate
    v0 = min(max(v_nom, -v_max), v_max)  # min/max keep the very float when inside the box
    w0 = min(max(omega_nom, -w_max), w_max)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if pts.shape[0] == 0:
        return SafetyResult(v0, w0, False, math.inf, False)
    a, b, _ = barrier_rows(pts, point_velocities, params)
    min_distance = float(np.sqrt(np.min(pts[:, 0] * pts[:, 0] + pts[:, 1] * pts[:, 1]))) - params.radius
    if np.all(a[:, 0] * v0 + a[:, 1] * w0 >= b):
        return SafetyResult(v0, w0, False, min_distance, False)
    solution = solve_qp(v0, w0, a, b, v_max, w_max, params.turn_weight)
    if solution is None:
        return SafetyResult(0.0, _turn_away(w0, a[:, 1], b, w_max), True, min_distance, True)
    return SafetyResult(solution[0], solution[1], True, min_distance, False)


@lru_cache(maxsize=32)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, 1)


def solve_qp(v0: float, w0: float, a: np.ndarray, b: np.ndarray, v_max: float, w_max: float,
             weight: float) -> tuple[float, float] | None:
    """argmin (v - v0)^2 + weight (omega - w0)^2 s.t. a @ (v, omega) >= b, |v| <= v_max,
    |omega| <= w_max, exactly, by the candidate enumeration proved in the module docstring;
    None when the feasible set is empty."""
    s = math.sqrt(weight)
    k = a.shape[0]
    # Half-planes g . y >= c in the scaled coordinates y = (v, s omega), box last.
    g = np.empty((k + 4, 2))
    g[:k, 0], g[:k, 1] = a[:, 0], a[:, 1] / s
    g[k:] = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
    c = np.concatenate([b, (-v_max, -v_max, -s * w_max, -s * w_max)])
    y0 = np.array([v0, s * w0])
    # dot products written out (no BLAS: its kernels round differently on different CPUs)
    gg = g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1]  # > 0: n_kx = 0 leaves l n_ky = +-l != 0
    proj = y0 + ((c - (g[:, 0] * y0[0] + g[:, 1] * y0[1])) / gg)[:, None] * g
    i, j = _pairs(k + 4)
    det = g[i, 0] * g[j, 1] - g[i, 1] * g[j, 0]
    ok = np.abs(det) > 1e-12 * np.sqrt(gg[i] * gg[j])
    i, j, det = i[ok], j[ok], det[ok]
    verts = np.stack([(c[i] * g[j, 1] - g[i, 1] * c[j]) / det, (g[i, 0] * c[j] - c[i] * g[j, 0]) / det], axis=1)
    cand = np.concatenate([y0[None], proj, verts])
    feasible = np.all(cand[:, :1] * g[:, 0] + cand[:, 1:] * g[:, 1] >= c - _FEASIBILITY_TOL, axis=1)
    if not np.any(feasible):
        return None
    gap = cand - y0
    cost = np.where(feasible, gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1], np.inf)
    best = cand[int(np.argmin(cost))]
    # The tolerance may leave a candidate a hair outside the box; the box is a hard limit.
    return min(max(float(best[0]), -v_max), v_max), min(max(float(best[1]) / s, -w_max), w_max)


def _turn_away(w0: float, a_w: np.ndarray, b: np.ndarray, w_max: float) -> float:
    """The fallback's turn rate: argmax over |omega| <= w_max of min_k (a_w,k omega - b_k)
    (a concave piecewise-linear function: its maximum is at an end or a crossing)."""
    i, j = _pairs(a_w.shape[0]) if a_w.shape[0] > 1 else (np.empty(0, int), np.empty(0, int))
    da = a_w[i] - a_w[j]
    nz = np.abs(da) > 1e-15
    crossings = (b[i][nz] - b[j][nz]) / da[nz]
    cand = np.clip(np.concatenate([[-w_max, w_max, w0], crossings]), -w_max, w_max)
    worst = np.min(a_w[None, :] * cand[:, None] - b[None, :], axis=1)
    best = worst >= np.max(worst) - 1e-12
    return float(cand[best][np.argmin(np.abs(cand[best] - w0))])


def _edges(outlines: Sequence[np.ndarray], closed: bool | Sequence[bool]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    flags = [closed] * len(outlines) if isinstance(closed, bool) else list(closed)
    starts, ends, ids = [], [], []
    for index, (outline, is_closed) in enumerate(zip(outlines, flags, strict=True)):
        s, e = outline_edges(outline, is_closed)
        starts.append(s)
        ends.append(e)
        ids.append(np.full(len(s), index))
    return np.concatenate(starts), np.concatenate(ends), np.concatenate(ids)


def measure_obstacles(pose: np.ndarray, outlines: Sequence[np.ndarray], sensing_range: float, *,
                      closed: bool | Sequence[bool] = True, velocities: np.ndarray | None = None,
                      lookahead: float | tuple[float, float] = 0.0,
                      per_edge: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """The body-frame proximity measurement of a robot at ``pose`` (x, y, theta), from world data.

    For each outline ((M_i, 2) world points; ``closed`` per outline or for all), the point of
    the outline nearest to the reference point p + R(theta) q (q = ``lookahead``, a body-frame
    offset (l, l_y), or l for (l, 0)), kept when it is within sensing_range of that point;
    with ``per_edge`` one such point per edge instead (exact barriers for non-convex outlines,
    module docstring).  ``lookahead = params.lookahead_point`` gives the points the barrier's
    guarantee is stated for; 0 the points nearest the centre.

    Args:
        velocities: optional (n_outlines, 2) world velocity of each (rigidly translating)
            outline.

    Returns:
        points (K, 2) in the body frame (x forward, y left), in outline (then edge) order, and
        their velocities (K, 2) in the body frame (None without ``velocities``).
    """
    x, y, theta = (float(q) for q in pose)
    cos_t, sin_t = fm.cos(theta), fm.sin(theta)
    if len(outlines) == 0:
        return np.empty((0, 2)), (None if velocities is None else np.empty((0, 2)))
    starts, ends, ids = _edges(outlines, closed)
    qx, qy = (float(lookahead), 0.0) if np.ndim(lookahead) == 0 else (float(q) for q in lookahead)
    ref = np.array([x + cos_t * qx - sin_t * qy, y + sin_t * qx + cos_t * qy])
    d = ends - starts
    len2 = np.maximum(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], 1e-300)
    t = np.clip(((ref[0] - starts[:, 0]) * d[:, 0] + (ref[1] - starts[:, 1]) * d[:, 1]) / len2, 0.0, 1.0)
    nearest = starts + t[:, None] * d
    dist = fm.hypot(nearest[:, 0] - ref[0], nearest[:, 1] - ref[1])
    if per_edge:
        keep = np.flatnonzero(dist <= sensing_range)
    else:
        order = np.lexsort((dist, ids))  # by outline, nearest edge first
        first = order[np.r_[0, np.flatnonzero(np.diff(ids[order])) + 1]]
        keep = first[dist[first] <= sensing_range]
    dx, dy = nearest[keep, 0] - x, nearest[keep, 1] - y
    body = np.stack([cos_t * dx + sin_t * dy, -sin_t * dx + cos_t * dy], axis=1)  # R(theta)^T (o - p)
    if velocities is None:
        return body, None
    u = np.asarray(velocities, dtype=float).reshape(-1, 2)[ids[keep]]
    return body, np.stack([cos_t * u[:, 0] + sin_t * u[:, 1], -sin_t * u[:, 0] + cos_t * u[:, 1]], axis=1)


def nearest_outline_points(pose: np.ndarray, outlines: Sequence[np.ndarray], sensing_range: float, *,
                           closed: bool | Sequence[bool] = True, lookahead: float | tuple[float, float] = 0.0,
                           per_edge: bool = False) -> np.ndarray:
    """(K, 2) body-frame points of :func:`measure_obstacles`, without velocities."""
    return measure_obstacles(pose, outlines, sensing_range, closed=closed, lookahead=lookahead,
                             per_edge=per_edge)[0]
