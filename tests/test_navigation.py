"""Leader navigation (flowform.navigation): the leader follows the field to the goal and its
disc never touches a true obstacle outline, or it stops with a clear failure status."""

from __future__ import annotations

from collections import Counter
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from flowform.geometry import signed_distance
from flowform.kinematics import step_pose
from flowform.navigation import LeaderController, Status, StreamlineEnd, build_field, trace_streamline
from flowform.randomness import make_rng
from flowform.scenario import ScenarioError, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"


def run_leader(scenario):
    """Step only the leader at ``scenario.tc`` until it stops or the duration runs out.

    Returns (status, ticks, (T, 2) positions visited)."""
    field = build_field(scenario)
    controller = LeaderController(scenario, field)
    pose = np.array(scenario.leader["start"], dtype=float)
    positions = [pose[:2]]
    status = Status.TIMEOUT
    for _ in range(scenario.max_ticks):
        cmd = controller.command(pose)
        assert np.isfinite(cmd.v) and np.isfinite(cmd.omega)
        assert 0.0 <= cmd.v <= scenario.leader["max_speed"]
        assert abs(cmd.omega) <= scenario.leader["max_turn_rate"]
        if cmd.status != Status.RUNNING:
            status = cmd.status
            break
        pose = step_pose(pose, cmd.v, cmd.omega, scenario.tc)
        positions.append(pose[:2])
    return status, len(positions) - 1, np.array(positions)


def disc_clearance(scenario, positions):
    """(T,) distance from the leader's disc to the nearest true outline at every tick."""
    gaps = [signed_distance(positions, np.array(o["points"]), o["closed"])
            for o in scenario.data["obstacles"]]
    return np.min(gaps, axis=0) - scenario.robot_radius


def test_paper_leader_arrives_without_touching_obstacles():
    scenario = load_scenario(PAPER)
    status, ticks, positions = run_leader(scenario)
    assert status == Status.ARRIVED
    assert ticks < scenario.max_ticks
    goal = np.array(scenario.leader["goal"])
    assert np.hypot(*(positions[-1] - goal)) <= scenario.leader["capture_radius"]
    # a step is at most max_speed * tc long, so the ticks sample the path densely
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert np.max(steps) <= scenario.leader["max_speed"] * scenario.tc * (1.0 + 1e-12)
    assert np.all(disc_clearance(scenario, positions) > 0.0)


def test_paper_streamline_reaches_goal():
    scenario = load_scenario(PAPER)
    field = build_field(scenario)
    goal = np.array(scenario.leader["goal"])
    start = np.array(scenario.leader["start"])
    streamline = trace_streamline(field, start, goal, scenario.leader["capture_radius"])
    assert streamline.end == StreamlineEnd.GOAL
    path = streamline.points
    assert np.hypot(*(path[-1] - goal)) <= scenario.leader["capture_radius"]
    assert np.all(disc_clearance(scenario, path) > 0.0)
    # the path is traced with a fixed step of 0.25 m by arc length
    np.testing.assert_allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.25, rtol=1e-3)


# -- randomised obstacle fields ----------------------------------------------------------------

START = [0.0, 0.0, 0.0]
GOAL = [60.0, 0.0]


def _base(obstacles, name):
    return {
        "name": name,
        "tc": 0.05,
        "duration": 200.0,
        "robot": {"radius": 0.2, "safety_margin": 1.0},
        "flow": {"free_stream": [0.8, 0.0], "source": {"position": [-10.0, 0.0], "strength": 20.0},
                 "sink": {"position": GOAL, "strength": 40.0}},
        "obstacles": obstacles,
        "leader": {"start": START, "goal": GOAL},
    }


def _irregular_outline(rng, center, size, n_points):
    angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, n_points))
    radii = size * rng.uniform(0.6, 1.3, n_points)
    return (np.asarray(center) + np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])).tolist()


@cache
def random_field(k):
    """2-4 irregular closed outlines between start and goal; redrawn until the scenario is valid
    (start, goal, source and sink outside every safety boundary, boundaries disjoint)."""
    rng = make_rng(k, "test-navigation")
    for _ in range(200):
        obstacles = [
            {"name": f"rock{j}",
             "points": _irregular_outline(rng, [rng.uniform(12.0, 48.0), rng.uniform(-8.0, 8.0)],
                                          rng.uniform(2.0, 5.0), int(rng.integers(8, 13)))}
            for j in range(int(rng.integers(2, 5)))
        ]
        try:
            return scenario_from_dict(_base(obstacles, f"random{k}"), f"random-field-{k}")
        except ScenarioError:
            continue
    raise AssertionError(f"no valid field drawn for k={k}")


def test_random_fields_never_pass_through_obstacles():
    outcomes = Counter()
    for k in range(8):
        scenario = random_field(k)
        status, ticks, positions = run_leader(scenario)
        assert status in (Status.ARRIVED, Status.STAGNATION, Status.TIMEOUT)
        clearance = disc_clearance(scenario, positions)
        assert np.all(clearance > 0.0), (k, status, float(clearance.min()))
        if status == Status.ARRIVED:
            assert np.hypot(*(positions[-1] - GOAL)) <= scenario.leader["capture_radius"]
            assert ticks < scenario.max_ticks
        elif status == Status.TIMEOUT:
            assert ticks == scenario.max_ticks
        outcomes[status] += 1
    assert outcomes[Status.ARRIVED] >= 6, outcomes


def test_random_fields_are_valid_and_varied():
    # The generator is what the test above relies on: obstacles between start and goal.
    counts = set()
    for k in range(8):
        scenario = random_field(k)
        counts.add(len(scenario.data["obstacles"]))
        for ob in scenario.data["obstacles"]:
            pts = np.array(ob["points"])
            assert 8 <= len(pts) <= 12
            assert START[0] < pts[:, 0].mean() < GOAL[0]
    assert len(counts) >= 2


def test_symmetric_start_upstream_of_circle_arrives_or_stagnates():
    # Free stream along +x, source behind the start, sink ahead, one circular obstacle on the
    # symmetry line: the leader heads for the front stagnation point of the boundary.
    angles = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    circle = (np.array([20.0, 0.0]) + 3.0 * np.column_stack([np.cos(angles), np.sin(angles)])).tolist()
    raw = _base([{"name": "disc", "points": circle}], "symmetric")
    raw["flow"]["source"]["position"] = [-10.0, 0.0]
    raw["flow"]["sink"]["position"] = [40.0, 0.0]
    raw["leader"] = {"start": [0.0, 0.0, 0.0], "goal": [40.0, 0.0]}
    scenario = scenario_from_dict(raw, "symmetric")
    status, _, positions = run_leader(scenario)
    assert status in (Status.ARRIVED, Status.STAGNATION)
    assert np.all(disc_clearance(scenario, positions) > 0.0)
    if status == Status.STAGNATION:
        # it stopped where the field vanishes, in front of the obstacle
        field = build_field(scenario)
        assert np.hypot(*field.velocity(positions[-1])) < scenario.leader["stagnation_speed"]
        assert positions[-1][0] < 20.0


def test_controller_stops_at_goal_and_at_stagnation():
    # A source of strength 2 pi in a unit stream along +x (Rankine half-body, no obstacle):
    # the flow stagnates exactly at (-1, 0), where U + sigma / (2 pi r) = 0.
    scenario = scenario_from_dict(
        {"flow": {"free_stream": [1.0, 0.0], "source": {"position": [0.0, 0.0], "strength": 2.0 * np.pi},
                  "sink": {"position": [500.0, 0.0], "strength": 0.0}},
         "obstacles": [], "leader": {"start": [-3.0, 0.0, 0.0], "goal": [10.0, 0.0]}}, "rankine")
    controller = LeaderController(scenario, build_field(scenario))
    stop = controller.command(np.array([-1.0, 0.0, 0.3]))
    assert stop.status == Status.STAGNATION and stop.v == 0.0 and stop.omega == 0.0
    assert stop.flow_speed < 1e-12
    at_goal = controller.command(np.array([10.5, 0.5, 2.0]))
    assert at_goal.status == Status.ARRIVED and at_goal.v == 0.0 and at_goal.omega == 0.0
    # Heading against the flow: no forward speed, full turn rate.
    back = controller.command(np.array([-5.0, 3.0, np.pi]))
    assert back.status == Status.RUNNING
    assert back.v == 0.0
    assert abs(back.omega) == pytest.approx(scenario.leader["max_turn_rate"])
    # Heading along the flow: speed min(|V|, max_speed), no turn.
    p = np.array([-5.0, 3.0])
    u, v = scenario.flow["free_stream"] + p / (p @ p)  # U + sigma / (2 pi) * p / |p|^2
    along = controller.command(np.array([p[0], p[1], np.arctan2(v, u)]))
    assert along.omega == pytest.approx(0.0, abs=1e-12)
    assert along.v == pytest.approx(min(np.hypot(u, v), scenario.leader["max_speed"]), rel=1e-12)


def test_symmetric_run_is_stagnation_upstream_of_rankine_body():
    # The same half-body: a leader started on its axis, facing downstream, drives into the
    # stagnation point and reports it (it cannot go around without a sideways push).
    scenario = scenario_from_dict(
        {"tc": 0.05, "duration": 60.0,
         "flow": {"free_stream": [1.0, 0.0], "source": {"position": [0.0, 0.0], "strength": 2.0 * np.pi},
                  "sink": {"position": [500.0, 0.0], "strength": 0.0}},
         "obstacles": [], "leader": {"start": [-6.0, 0.0, 0.0], "goal": [10.0, 0.0]}}, "rankine")
    status, _, positions = run_leader(scenario)
    assert status == Status.STAGNATION
    assert positions[-1] == pytest.approx([-1.0, 0.0], abs=0.05)
