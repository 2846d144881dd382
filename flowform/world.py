"""The world: true robot poses, sensing, integration and the end of the run.

Time model (one tick k, t = k * tc; the same in-process and over the bus):

1. ``observe(k)``: the world publishes every true pose p_i(k) and, for each follower i,
   the noisy measurement y_i(k) = (phi, alpha) + n, n ~ N(0, diag(h_phi, h_alpha)),
   drawn from follower i's own seeded stream (randomness.py).
2. The leader computes U_1(k) from p_1(k); follower i computes U_i(k) from y_i(k), its
   leader's command U_{i-1}(k-1) (communicated one tick earlier) and its own U_i(k-1).
3. ``advance(k, U(k))``: the world checks collisions at p(k), decides whether the run ends,
   and otherwise integrates p(k+1) = Euler(p(k), U(k), tc) (Eq. 19).

Followers use the leader's command of the previous tick so that all followers of a tick can
compute in parallel (one bus hop per tick instead of n); over one tick the inputs the UKF
propagates with are exact, only the controller's feed-forward is one tick old.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowform import fpmath as fm
from flowform.conventions import BEARING_REFERENCE, wrap
from flowform.geometry import signed_distance
from flowform.kinematics import relative_state, step_poses
from flowform.navigation import Status
from flowform.randomness import MEASUREMENT_NOISE, make_rng, standard_normal
from flowform.safety import measure_obstacles
from flowform.scenario import Scenario

#: Clearance (m) below which the world computes exact distances to an outline.
BROAD_PHASE = 1.0
#: Sides of the polygon a standing robot's disc is to the others' range sensors.
STANDING_SIDES = 16
#: Ticks of measurement noise drawn at once from each follower's stream (standard_normal of
#: (B, 2) gives the numbers of B draws of (2,)).
NOISE_BLOCK = 256


@dataclass
class Outcome:
    """Why and when the run ended (``status`` is RUNNING while it goes on)."""

    status: Status
    tick: int
    message: str


class World:
    """True state of all robots; the only owner of randomness during a run."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.tc = scenario.tc
        self.poses = scenario.start_poses()
        self.n = len(self.poses)
        self.radius = scenario.robot_radius
        # One stream per follower: adding robots does not change the others' noise.
        self._rngs = [make_rng(scenario.seed, f"{MEASUREMENT_NOISE}/{i}") for i in range(2, self.n + 1)]
        # each stream's draws NOISE_BLOCK ticks ahead (the same numbers as one draw per tick)
        self._noise = np.zeros((self.n - 1, NOISE_BLOCK, 2))
        self._noise_next = np.full(self.n - 1, NOISE_BLOCK)  # next unused row of each block
        est = scenario.estimator
        self.noise_std = np.sqrt(  # (phi, alpha) measurement noise, std
            [est["bearing_noise_var"], est["heading_noise_var"]])
        self._outlines = [(np.array(o["points"]), o["closed"], o["name"]) for o in scenario.data["obstacles"]]
        self.motions = scenario.motions()
        self._moving_tick = -1  # the tick _moving_now last evaluated
        self.tick = 0
        # follower i -> the robot it follows (i-1 until a re-link); robots lost during the run
        self.leader_of = {i: i - 1 for i in range(2, self.n + 1)}
        self.lost: set[int] = set()
        # the late-join slots (formation.late_join) not joined yet: parked at their start pose
        late = scenario.formation.get("late_join", 0)
        self.waiting: set[int] = set(range(self.n - late + 1, self.n + 1))
        self.safety = scenario.safety("leader")  # the sensor's range and reference point are shared
        # Bounding circle of each outline: robots far outside it skip the exact distance.
        self._bounds = [(pts.mean(axis=0), float(np.max(np.linalg.norm(pts - pts.mean(axis=0), axis=1))))
                        for pts, _, _ in self._outlines]

    def true_relative_state(self, index: int) -> tuple[float, float, float]:
        """(rho, phi, alpha) of robot ``index`` (2..n) to its leader, from true poses."""
        return relative_state(self.poses[self.leader_of[index] - 1], self.poses[index - 1])

    def measure(self) -> list[tuple[int, float, float]]:
        """Noisy (i, phi, alpha) for the followers 2..n in the run (not lost, not waiting to
        join), in that order (step 1)."""
        robots, phi, alpha = self.measure_arrays()
        return list(zip(robots.tolist(), phi.tolist(), alpha.tolist(), strict=True))

    def measure_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`measure` as arrays: the robots i, phi and alpha, each (M,)."""
        if self.n < 2:
            return np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros(0)
        # every follower's true state to its current leader at once (relative_state on arrays),
        # its noise from its own stream
        leaders = [self.leader_of[i] - 1 for i in range(2, self.n + 1)]
        _, phis, alphas = relative_state(self.poses[leaders], self.poses[1:])
        absent = self.lost | self.waiting
        present = np.array([k for k in range(self.n - 1) if k + 2 not in absent], dtype=np.intp)
        phi, alpha = self.noisy(phis[present], alphas[present], self._draw_noise(present))
        return present + 2, np.asarray(phi, dtype=float).reshape(-1), np.asarray(alpha, dtype=float).reshape(-1)

    def noisy(self, phi: np.ndarray, alpha: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measurement y = (phi, alpha) + n of true (phi, alpha), n = ``normals`` (..., 2)
        times the noise's std (step 1), wrapped; element-wise on any batch."""
        noise = normals * self.noise_std
        return wrap(phi + noise[..., 0]), wrap(alpha + noise[..., 1])

    def noise_ahead(self, ticks: int) -> np.ndarray:
        """(n - 1, ticks, 2) standard normals: what :meth:`_draw_noise` would give each follower
        over its next ``ticks`` draws (every follower in the run every tick), drawn in the same
        blocks; the streams move on as if those ticks had run.  Replay checks a run's bearings
        with it all at once."""
        out = np.empty((self.n - 1, ticks, 2))
        for k in range(self.n - 1):
            row = 0
            while row < ticks:
                if self._noise_next[k] >= NOISE_BLOCK:
                    self._refill(k)
                at = int(self._noise_next[k])
                take = min(NOISE_BLOCK - at, ticks - row)
                out[k, row:row + take] = self._noise[k, at:at + take]
                self._noise_next[k] = at + take
                row += take
        return out

    def _draw_noise(self, followers: np.ndarray) -> np.ndarray:
        """(len(followers), 2) standard normals: the next draw of each one's stream (followers
        0-based, robot = follower + 2)."""
        for k in followers[self._noise_next[followers] >= NOISE_BLOCK].tolist():
            self._refill(k)
        rows = self._noise_next[followers]
        self._noise_next[followers] = rows + 1
        return self._noise[followers, rows]

    def _refill(self, k: int) -> None:
        """Follower k's (0-based) next NOISE_BLOCK draws from its stream."""
        self._noise[k] = standard_normal(self._rngs[k], (NOISE_BLOCK, 2))
        self._noise_next[k] = 0

    def lose(self, robots: list[int]) -> dict[int, int]:
        """Followers ``robots`` are lost (their process died or stalled): they stop where they
        are, and whoever followed one of them follows the last robot in the run before it.
        Returns those re-linked, with their new leader."""
        self.lost.update(robots)
        relinked = {}
        for i, lead in sorted(self.leader_of.items()):
            if lead in self.lost and i not in self.lost and i not in self.waiting:
                self.leader_of[i] = relinked[i] = self.tail_before(i)
        return relinked

    def tail_before(self, robot: int) -> int:
        """The last robot before ``robot`` that is in the run (robot 1 always is)."""
        return max(j for j in range(1, robot) if j not in self.lost and j not in self.waiting)

    def spawn_pose(self, robot: int) -> np.ndarray:
        """Where late joiner ``robot`` enters (the rule ``--followers`` uses at tick 0): at its
        desired slot behind the robot it will follow, at twice the desired distance, with that
        robot's heading."""
        spec = self.scenario.followers[robot - 2]
        x, y, th = self.poses[self.tail_before(robot) - 1]
        sight = th + BEARING_REFERENCE + spec.bearing  # the line of sight at bearing phi_d
        gap = 2.0 * spec.distance
        return np.array([x - gap * fm.cos(sight), y - gap * fm.sin(sight), th])

    def spawn_blocked(self, robot: int, pose: np.ndarray) -> str | None:
        """Why ``robot`` cannot enter at ``pose`` now (None if it can): its disc would be less
        than the safety margin from an obstacle, or less than a robot radius from another
        robot's disc."""
        margin = self.safety.margin if self.safety is not None else 0.0
        for (outline, closed, name), shift in zip(self._outlines, self._offsets(), strict=True):
            gap = float(signed_distance(pose[None, :2] - shift, outline, closed)[0]) - self.radius
            if gap < margin:
                return f"{gap:.2f} m from obstacle '{name}'"
        others = np.delete(self.poses[:, :2], robot - 1, axis=0)
        gaps = fm.hypot(*(others - pose[:2]).T) - 2.0 * self.radius
        if len(gaps) and gaps.min() < self.radius:
            return f"{gaps.min():.2f} m from another robot"
        return None

    def join(self, robot: int, pose: np.ndarray) -> int:
        """Late joiner ``robot`` enters the run at ``pose``: it follows the last robot in the
        run before it (the tail).  Returns that robot."""
        self.waiting.discard(robot)
        self.poses[robot - 1] = pose
        self.leader_of[robot] = self.tail_before(robot)
        return self.leader_of[robot]

    def obstacle_states(self) -> dict[int, tuple[float, float, float, float]]:
        """Moving obstacle k -> (x, y, u, v) of its reference point at this tick (motion.py)."""
        shifts, velocities = self._moving_now()
        return {k: (float(motion.origin[0] + shifts[k][0]), float(motion.origin[1] + shifts[k][1]), *velocities[k])
                for k, motion in self.motions.items()}

    def _moving_now(self) -> tuple[list[np.ndarray], list[tuple[float, float]]]:
        """Each obstacle's displacement d(t) and velocity at this tick (zero for a static one),
        evaluated once per tick (sensing, the collision check and the obstacle poses share it)."""
        if self._moving_tick != self.tick:
            t = self.tick * self.tc
            self._moving = ([np.array(self.motions[k].displacement(t)) if k in self.motions else np.zeros(2)
                             for k in range(len(self._outlines))],
                            [self.motions[k].velocity_at(t) if k in self.motions else (0.0, 0.0)
                             for k in range(len(self._outlines))])
            self._moving_tick = self.tick
        return self._moving

    def _offsets(self) -> list[np.ndarray]:
        """Each obstacle's displacement d(t) at this tick (zero for a static one)."""
        return self._moving_now()[0]

    def proximity(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Robot i -> its range sensor's reading (body-frame points and velocities, one point
        per outline edge within the sensing range of its look-ahead point; safety.py), for the
        robots that see something.  A robot that stands (lost, or waiting to join) is an
        obstacle to the others' sensors: the outline of its disc (``standing_outline``)."""
        if self.safety is None:
            return {}
        reach = self.safety.sensing_range + self.safety.offset
        shifts, moving = self._moving_now()
        near_any = self._within_reach(self.poses[:, :2], reach)  # broad phase, for all robots at once
        standing = sorted(self.lost | self.waiting)
        outline_of = {j: self.standing_outline(j) for j in standing}  # once a tick, whoever sees it
        near_standing = {}
        for j in standing:
            close = fm.hypot(*(self.poses[:, :2] - self.poses[j - 1, :2]).T) - self.radius <= reach
            close[j - 1] = False
            near_standing[j] = close
        seen = near_any.any(axis=1)
        for close in near_standing.values():
            seen |= close
        out = {}
        for i in np.flatnonzero(seen).tolist():  # only the robots that see something
            ks = np.flatnonzero(near_any[i])
            bodies = [j for j in standing if near_standing[j][i]]
            velocities = np.array([moving[k] for k in ks] + [(0.0, 0.0)] * len(bodies)).reshape(-1, 2)
            outlines = [self._outlines[k][0] + shifts[k] for k in ks] + [outline_of[j] for j in bodies]
            points, vel = measure_obstacles(self.poses[i], outlines,
                                            self.safety.sensing_range,
                                            closed=[self._outlines[k][1] for k in ks] + [True] * len(bodies),
                                            velocities=velocities, per_edge=True,
                                            lookahead=self.safety.lookahead_point)
            if len(points):
                out[i + 1] = (points, vel)
        return out

    def may_sense(self, poses: np.ndarray) -> np.ndarray:
        """For robot poses (..., n, 3) of ticks with no robot standing and no obstacle moving:
        whether :meth:`proximity` could see anything at each (...,): some robot within its
        sensor's reach of an outline's bounding circle (its broad phase).  ValueError for a
        world with moving obstacles or standing robots (their outlines move or are not here)."""
        if self.motions or self.lost or self.waiting:
            raise ValueError("may_sense: only for static obstacles and no robot standing")
        if self.safety is None:
            return np.zeros(np.shape(poses)[:-2], dtype=bool)
        reach = self.safety.sensing_range + self.safety.offset
        return self._within_reach(np.asarray(poses, dtype=float)[..., :2], reach).any(axis=(-1, -2))

    def _within_reach(self, xy: np.ndarray, reach: float) -> np.ndarray:
        """(..., K): whether each of the positions ``xy`` (..., 2) is within ``reach`` of each
        outline's bounding circle, where the outlines are at this tick."""
        shifts = self._offsets()
        centers = np.array([center + shift for (center, _), shift in zip(self._bounds, shifts, strict=True)])
        radii = np.array([radius for _, radius in self._bounds])
        if not len(centers):
            return np.zeros((*xy.shape[:-1], 0), dtype=bool)
        gaps = fm.hypot(xy[..., None, 0] - centers[:, 0], xy[..., None, 1] - centers[:, 1])
        return gaps - radii <= reach

    def standing_outline(self, robot: int) -> np.ndarray:
        """(16, 2) polygon around the disc of ``robot`` where it stands (circumscribed: it holds
        the whole disc)."""
        angles = np.arange(STANDING_SIDES) * (2.0 * np.pi / STANDING_SIDES)
        reach = self.radius / fm.cos(np.pi / STANDING_SIDES)
        return self.poses[robot - 1, :2] + reach * np.column_stack([fm.cos(angles), fm.sin(angles)])

    def clearances(self, xy: np.ndarray | None = None) -> np.ndarray:
        """(n,) distance from each robot's disc to the nearest true obstacle outline (where
        it is at this tick); exact below ``BROAD_PHASE`` metres, a lower bound (from bounding
        circles) above it.  ``xy``: (M, 2) other positions instead of the robots' (with the
        obstacles where they are at this tick): (M,) distances."""
        xy = self.poses[:, :2] if xy is None else np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.full(len(xy), np.inf)
        for (outline, closed, _), (center, reach), shift in zip(self._outlines, self._bounds, self._offsets(),
                                                                 strict=True):
            bound = fm.hypot(xy[:, 0] - center[0] - shift[0], xy[:, 1] - center[1] - shift[1]) - reach - self.radius
            near = bound < BROAD_PHASE
            if np.any(near):
                bound[near] = signed_distance(xy[near] - shift, outline, closed) - self.radius
            out = np.minimum(out, bound)
        return out

    def check(self, tick: int, leader_status: Status, clear: np.ndarray | None = None) -> Outcome:
        """Step 3a: does the run end at this tick?  Collision first, then the leader's status,
        then the time limit.  ``clear``: the robots' clearances (:meth:`clearances`) if known."""
        clear = self.clearances() if clear is None else clear
        if np.any(clear < 0.0):
            i = int(np.argmin(clear))
            name = self._nearest_obstacle(i)
            return Outcome(Status.COLLISION, tick,
                           f"robot {i + 1} collided with obstacle '{name}' at t={tick * self.tc:.2f} s")
        if leader_status == Status.ARRIVED:
            return Outcome(Status.ARRIVED, tick, f"leader reached the goal at t={tick * self.tc:.2f} s")
        if leader_status == Status.STAGNATION:
            x, y, _ = self.poses[0]
            return Outcome(Status.STAGNATION, tick, f"leader stopped at a stagnation point of the flow "
                           f"at ({x:.2f}, {y:.2f}), t={tick * self.tc:.2f} s")
        if leader_status == Status.LOCAL_MINIMUM:
            x, y, _ = self.poses[0]
            return Outcome(Status.LOCAL_MINIMUM, tick, f"leader trapped in a local minimum of the potential field "
                           f"near ({x:.2f}, {y:.2f}), t={tick * self.tc:.2f} s")
        if tick >= self.scenario.max_ticks:
            return Outcome(Status.TIMEOUT, tick, f"time-out: goal not reached within {self.scenario.duration:g} s")
        return Outcome(Status.RUNNING, tick, "")

    def advance(self, commands: np.ndarray | list[tuple[float, float]]) -> None:
        """Step 3b: integrate every robot over one tick with its command ((n, 2) v, omega)."""
        v, omega = np.array(commands, dtype=float).reshape(-1, 2).T
        self.poses = step_poses(self.poses, v, omega, self.tc)
        self.tick += 1

    def _nearest_obstacle(self, robot: int) -> str:
        dists = [signed_distance(self.poses[robot : robot + 1, :2] - shift, o, c)[0]
                 for (o, c, _), shift in zip(self._outlines, self._offsets(), strict=True)]
        return self._outlines[int(np.argmin(dists))][2]
