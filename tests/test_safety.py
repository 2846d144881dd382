"""The safety filter (safety.py): identity far away, no collision in closed loop with the Euler
step (static disc, walls, a crossing obstacle), the barrier condition at every tick, the box,
the exact QP, the stop fallback and the body-frame measurement."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from flowform.conventions import wrap
from flowform.geometry import signed_distance
from flowform.kinematics import step_pose
from flowform.randomness import make_rng
from flowform.safety import (
    SafetyParams,
    barrier_rows,
    measure_obstacles,
    nearest_outline_points,
    safe_command,
    solve_qp,
)

PARAMS = SafetyParams()  # tc = 0.01


def disc(center: tuple[float, float], radius: float, n: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)]


def go_to(goal: tuple[float, float]) -> Callable[[np.ndarray], tuple[float, float]]:
    """A nominal command that drives straight through whatever lies on the way to ``goal``."""
    def command(pose: np.ndarray) -> tuple[float, float]:
        e = wrap(math.atan2(goal[1] - pose[1], goal[0] - pose[0]) - pose[2])
        return max(math.cos(e), 0.0), float(np.clip(2.0 * e, -1.5, 1.5))
    return command


def straight(pose: np.ndarray) -> tuple[float, float]:
    return 1.0, 0.0


def closed_loop(pose: tuple[float, float, float], outlines: list[np.ndarray], closed: bool,
                nominal: Callable[[np.ndarray], tuple[float, float]], seconds: float,
                velocities: np.ndarray | None = None, params: SafetyParams = PARAMS) -> dict[str, np.ndarray]:
    """Filtered unicycle with kinematics.step_pose; per tick: pose, command, true clearance of
    the disc to the outlines, the barrier of the look-ahead point to the (convex) outline set."""
    state = np.array(pose, dtype=float)
    rows: dict[str, list] = {k: [] for k in ("pose", "cmd", "clearance", "h", "active", "infeasible")}
    for k in range(round(seconds / params.tc)):
        now = [o + (0.0 if velocities is None else velocities[i] * k * params.tc) for i, o in enumerate(outlines)]
        pts, vel = measure_obstacles(state, now, params.sensing_range, closed=closed, velocities=velocities,
                                     lookahead=params.lookahead_point)
        result = safe_command(*nominal(state), pts, vel, params)
        c, s = math.cos(state[2]), math.sin(state[2])
        look = state[:2] + np.array([c * params.lookahead - s * params.lateral,
                                     s * params.lookahead + c * params.lateral])
        rows["pose"].append(state)
        rows["cmd"].append((result.v, result.omega))
        rows["clearance"].append(min(signed_distance(state[None, :2], o, closed)[0] for o in now) - params.radius)
        rows["h"].append(min(signed_distance(look[None], o, closed)[0] for o in now) - params.keep_out)
        rows["active"].append(result.active)
        rows["infeasible"].append(result.infeasible)
        state = step_pose(state, result.v, result.omega, params.tc)
    return {k: np.array(v) for k, v in rows.items()}


def assert_safe(run: dict[str, np.ndarray], params: SafetyParams = PARAMS) -> None:
    # The disc keeps the margin at every tick, and the barrier obeys the sampled CBF bound
    # h(k+1) >= (1 - gamma tc) h(k), i.e. (h(k+1) - h(k)) / tc + gamma h(k) >= 0.
    assert np.all(run["clearance"] >= params.margin - 1e-9), run["clearance"].min()
    h = run["h"]
    assert np.all(h >= -1e-9)
    assert np.all(np.diff(h) / params.tc + params.gamma * h[:-1] >= -1e-7)
    cmd = run["cmd"]
    assert np.all(np.abs(cmd[:, 0]) <= params.max_speed)
    assert np.all(np.abs(cmd[:, 1]) <= params.max_turn_rate)
    assert not run["infeasible"].any()


def test_far_from_obstacles_the_command_is_returned_bit_for_bit():
    rng = make_rng(0, "test-safety-far")
    for _ in range(200):
        v, w = float(rng.uniform(-1, 1)), float(rng.uniform(-1.5, 1.5))
        bearing = rng.uniform(-np.pi, np.pi, 5)
        pts = 2.5 * np.c_[np.cos(bearing), np.sin(bearing)]
        for points in (pts, np.empty((0, 2))):
            out = safe_command(v, w, points, None, PARAMS)
            assert (out.v, out.omega) == (v, w) and out.v is v and out.omega is w
            assert not out.active and not out.infeasible
    assert safe_command(0.3, 0.1, np.empty((0, 2)), None, PARAMS).min_distance == math.inf
    assert safe_command(0.3, 0.1, [[3.0, 4.0]], None, PARAMS).min_distance == pytest.approx(5.0 - PARAMS.radius)


@pytest.mark.parametrize("offset", [0.0, 0.05, -0.3])
def test_driving_at_a_disc_never_breaks_the_margin_and_goes_round(offset):
    run = closed_loop((0.0, offset, 0.0), [disc((5.0, 0.0), 1.0)], True, go_to((10.0, 0.0)), 20.0)
    assert_safe(run)
    assert run["active"].any()  # the nominal command alone would have hit the disc
    assert np.hypot(*(run["pose"][-1, :2] - (10.0, 0.0))) < 0.2  # it got round to the goal


@pytest.mark.parametrize("wall", [[[4.0, -5.0], [6.0, 5.0]], [[5.0, -5.0], [5.0, 5.0]]],
                         ids=["slanted", "square-on"])
def test_driving_at_a_wall_slides_along_it(wall):
    run = closed_loop((0.0, 0.0, 0.0), [np.array(wall)], False, straight, 20.0)
    assert_safe(run)
    assert run["active"].any()
    # It keeps moving: along the wall (y grows), not stopped in front of it.
    assert run["pose"][-1, 1] > 10.0
    assert np.all(np.abs(run["cmd"][-500:, 0]) > 0.5)


def test_a_crossing_obstacle_is_avoided():
    # A disc of 0.5 m crosses the robot's path at 1 m/s, timed to hit it without the filter.
    outline, velocity = disc((5.0, -5.0), 0.5), np.array([[0.0, 1.0]])
    unfiltered = np.array([[t, 0.0] for t in np.arange(0.0, 10.0, 0.01)])
    centres = np.array([5.0, -5.0]) + np.arange(0.0, 10.0, 0.01)[:, None] * velocity
    assert np.min(np.hypot(*(unfiltered - centres).T)) < 0.5 + PARAMS.radius  # would collide
    run = closed_loop((0.0, 0.0, 0.0), [outline], True, straight, 10.0, velocities=velocity)
    assert_safe(run)


def test_every_active_command_satisfies_every_constraint_and_is_the_qp_optimum():
    rng = make_rng(1, "test-safety-qp")
    w = PARAMS.turn_weight
    grid_v, grid_w = np.meshgrid(np.linspace(-1, 1, 401), np.linspace(-1.5, 1.5, 401))
    checked, infeasible = 0, 0
    for _ in range(300):
        k = int(rng.integers(1, 6))
        # Points just outside the keep-out disc round p_l, where the constraints bite.
        angle, gap = rng.uniform(-np.pi, np.pi, k), rng.uniform(0.005, 0.15, k)
        pts = np.array(PARAMS.lookahead_point) + (PARAMS.keep_out + gap)[:, None] * np.c_[np.cos(angle), np.sin(angle)]
        vel = rng.uniform(-0.3, 0.3, pts.shape)
        v_nom, w_nom = float(rng.uniform(-1, 1)), float(rng.uniform(-1.5, 1.5))
        out = safe_command(v_nom, w_nom, pts, vel, PARAMS)
        a, b, _ = barrier_rows(pts, vel, PARAMS)
        ok = a[:, 0, None, None] * grid_v + a[:, 1, None, None] * grid_w >= b[:, None, None]
        feasible = np.all(ok, axis=0)
        if out.infeasible:
            assert not feasible.any() and out.v == 0.0
            infeasible += 1
            continue
        assert abs(out.v) <= PARAMS.max_speed and abs(out.omega) <= PARAMS.max_turn_rate
        assert np.all(a @ (out.v, out.omega) >= b - 1e-9)
        # No feasible grid point is cheaper than the solver's answer.
        cost = (out.v - v_nom) ** 2 + w * (out.omega - w_nom) ** 2
        grid_cost = (grid_v - v_nom) ** 2 + w * (grid_w - w_nom) ** 2
        assert cost <= np.min(grid_cost[feasible]) + 1e-12
        checked += out.active
    assert checked > 100 and infeasible < 30


def test_single_constraint_closed_form():
    # One wall-like constraint v >= c (a = (1, 0)): the optimum keeps omega and sets v = c.
    a, b = np.array([[1.0, 0.0]]), np.array([-0.2])
    assert solve_qp(0.5, 0.7, a, b, 1.0, 1.5, 0.01) == pytest.approx((0.5, 0.7))
    v, w = solve_qp(-0.8, 0.7, a, b, 1.0, 1.5, 0.01)
    assert (v, w) == pytest.approx((-0.2, 0.7))
    # A slanted one: projection onto v + omega >= 1 in y = (v, sqrt(w) omega).
    weight = 0.25
    v, w = solve_qp(0.0, 0.0, np.array([[1.0, 1.0]]), np.array([1.0]), 2.0, 2.0, weight)
    lam = 1.0 / (1.0 + 1.0 / weight)
    assert (v, w) == pytest.approx((lam, lam / weight))
    # With the box, 0.1 v + omega >= 1.6 leaves the single corner (1, 1.5).
    v, w = solve_qp(0.0, 0.0, np.array([[0.1, 1.0]]), np.array([1.6]), 1.0, 1.5, 1.0)
    assert w == pytest.approx(1.5) and v == pytest.approx(1.0)
    assert solve_qp(0.0, 0.0, np.array([[1.0, 0.0]]), np.array([1.5]), 1.0, 1.5, 1.0) is None


def test_boxed_in_falls_back_to_stop_and_turn_away():
    # Points all round, inside the keep-out: no command satisfies all; the robot stops.
    ring = 0.35 * np.c_[np.cos(np.linspace(0, 2 * np.pi, 8, endpoint=False)),
                        np.sin(np.linspace(0, 2 * np.pi, 8, endpoint=False))]
    out = safe_command(0.8, 0.0, ring, None, PARAMS)
    assert out.infeasible and out.active and out.v == 0.0
    assert abs(out.omega) <= PARAMS.max_turn_rate
    tight = np.array([[0.3, 0.12], [-1.0, 0.0]])  # a point close front-left, another far behind
    tight = np.vstack([tight, [[0.0, -0.3]]])      # and one close on the right
    out = safe_command(0.5, 0.0, tight, None, PARAMS)
    assert out.infeasible and out.v == 0.0
    # omega maximises the worst slack over the turn-rate range (checked on a fine grid).
    a, b, _ = barrier_rows(tight, None, PARAMS)
    worst = np.min(a[:, 1, None] * np.linspace(-1.5, 1.5, 3001) - b[:, None], axis=0)
    assert np.min(a[:, 1] * out.omega - b) >= worst.max() - 1e-9
    # Stopping keeps the disc where it is: the clearance to static points cannot shrink.
    pose = np.array([0.0, 0.0, 0.3])
    assert np.array_equal(step_pose(pose, out.v, out.omega, PARAMS.tc)[:2], pose[:2])


def test_the_nominal_command_is_clipped_to_the_box():
    out = safe_command(3.0, -9.0, np.empty((0, 2)), None, PARAMS)
    assert (out.v, out.omega) == (PARAMS.max_speed, -PARAMS.max_turn_rate)


def test_parameters_are_checked():
    with pytest.raises(ValueError, match="gamma"):
        SafetyParams(gamma=100.0, tc=0.01)
    with pytest.raises(ValueError, match="sensing_range"):
        SafetyParams(sensing_range=0.5)
    with pytest.raises(ValueError, match="radius"):
        SafetyParams(radius=0.0)


def test_body_frame_measurement_matches_the_geometry():
    square = np.array([[2.0, -1.0], [4.0, -1.0], [4.0, 1.0], [2.0, 1.0]])
    wall = np.array([[-1.0, 3.0], [1.0, 3.0]])
    far = disc((50.0, 50.0), 1.0)
    # Robot at the origin heading +y: the square is to its right, the wall 3 m ahead.
    pose = np.array([0.0, 0.0, np.pi / 2])
    pts = nearest_outline_points(pose, [square, wall, far], 5.0, closed=[True, False, True])
    assert pts == pytest.approx(np.array([[0.0, -2.0], [3.0, 0.0]]))
    # The range drops the wall at 3 m.
    assert nearest_outline_points(pose, [square, wall], 2.5, closed=[True, False]).shape == (1, 2)
    # Random poses: body points map back to world points on the outline at the exact distance.
    rng = make_rng(2, "test-safety-measure")
    for _ in range(100):
        pose = np.r_[rng.uniform(-3, 6, 2), rng.uniform(-np.pi, np.pi)]
        pts, vel = measure_obstacles(pose, [square, wall], 20.0, closed=[True, False],
                                     velocities=np.array([[1.0, 0.0], [0.0, -2.0]]))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        world = pose[:2] + pts @ np.array([[c, s], [-s, c]])
        for index, (outline, closed) in enumerate(((square, True), (wall, False))):
            true = abs(signed_distance(pose[None, :2], outline, closed)[0])
            assert np.hypot(*(world[index] - pose[:2])) == pytest.approx(true, abs=1e-12)
            assert abs(signed_distance(world[index][None], outline, closed)[0]) < 1e-12
        # Velocities rotate into the body frame: |u| is kept, the square's +x becomes (cos, -sin).
        assert vel[0] == pytest.approx([c, -s]) and vel[1] == pytest.approx([-2.0 * s, -2.0 * c])
    # Reference at the look-ahead point, and one point per edge.
    pose = np.array([0.0, 0.0, 0.0])
    pts = nearest_outline_points(pose, [square], 10.0, lookahead=(1.0, 0.5))
    assert pts == pytest.approx(np.array([[2.0, 0.5]]))
    assert nearest_outline_points(pose, [square], 10.0, per_edge=True).shape == (4, 2)
    assert measure_obstacles(pose, [], 5.0)[0].shape == (0, 2)
