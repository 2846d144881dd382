"""Moving obstacles: prescribed motion, the moving-body boundary condition, the world's state."""

from __future__ import annotations

import numpy as np
import pytest

from flowform.motion import build_motion
from flowform.panel import PanelField, circle_nodes

SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])  # reference point (1, 1)


def test_constant_velocity_and_waypoint_motions():
    m = build_motion({"type": "velocity", "velocity": [0.5, -0.25]}, SQUARE)
    assert m.displacement(4.0) == (2.0, -1.0)
    assert m.velocity_at(4.0) == (0.5, -0.25)
    # waypoints at 1 m/s: (1, 1) -> (4, 1) -> (4, 5), 3 m then 4 m; it stops at the last one
    w = build_motion({"type": "waypoints", "points": [[4.0, 1.0], [4.0, 5.0]], "speed": 1.0, "loop": False}, SQUARE)
    assert w.displacement(1.5) == pytest.approx((1.5, 0.0))
    assert w.displacement(5.0) == pytest.approx((3.0, 2.0))
    assert w.velocity_at(5.0) == pytest.approx((0.0, 1.0))
    assert w.displacement(100.0) == pytest.approx((3.0, 4.0)) and w.velocity_at(100.0) == (0.0, 0.0)
    # a closed loop back to the start repeats every 3 + 4 + 5 = 12 s
    loop = build_motion({"type": "waypoints", "points": [[4.0, 1.0], [4.0, 5.0]], "speed": 1.0, "loop": True},
                        SQUARE)
    for t in (0.7, 3.3, 9.1):
        assert loop.displacement(t + 12.0) == pytest.approx(loop.displacement(t))
    assert loop.displacement(12.0) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert np.hypot(*loop.velocity_at(9.0)) == pytest.approx(1.0)


def test_moving_cylinder_has_no_relative_normal_flow_and_is_galilean():
    """A cylinder translating at U_b through still fluid: (V - U_b) . n = 0 at every collocation
    point, and the field equals that of a stream -U_b past the cylinder at rest, plus U_b."""
    nodes = circle_nodes((0.0, 0.0), 2.0, 40)
    u_b = (0.6, -0.3)
    rest = PanelField([nodes])
    moving = rest.moved([(0.0, 0.0)], [u_b])
    rel = moving.velocity(moving.collocation_points) - np.array(u_b)
    normal = np.einsum("ik,ik->i", rel, moving.normals)
    assert np.max(np.abs(normal)) < 1e-12
    stream = PanelField([nodes], free_stream=(-u_b[0], -u_b[1]))
    pts = np.array([[3.0, 0.5], [-2.5, 2.5], [0.0, -6.0], [10.0, 4.0]])
    np.testing.assert_allclose(moving.velocity(pts), stream.velocity(pts) + np.array(u_b), atol=1e-12)
    # the far field of a translating cylinder is a doublet: it decays as 1/r^2
    far = np.array([[40.0, 0.0], [80.0, 0.0]])
    speed = np.hypot(*moving.velocity(far).T)
    assert speed[0] / speed[1] == pytest.approx(4.0, rel=0.05)


def test_moved_field_equals_a_fresh_solve_and_reuses_the_factors_of_one_body():
    """Shifting one of two bodies gives the same strengths as assembling the whole system anew;
    a lone body keeps its influence matrix and LU factors however it moves."""
    a, b = circle_nodes((0.0, 0.0), 2.0, 40), circle_nodes((10.0, 3.0), 1.5, 40)
    base = PanelField([a, b], free_stream=(1.0, 0.2), sources=[((-20.0, 0.0), 5.0)], sinks=[((30.0, 5.0), 8.0)])
    shift, vel = np.array([1.5, -2.0]), (0.3, 0.1)
    moved = base.moved([(0.0, 0.0), tuple(shift)], [(0.0, 0.0), vel])
    fresh = PanelField([a, b + shift], free_stream=(1.0, 0.2), sources=[((-20.0, 0.0), 5.0)],
                       sinks=[((30.0, 5.0), 8.0)], body_velocities=[(0.0, 0.0), vel])
    np.testing.assert_allclose(moved.influence_matrix, fresh.influence_matrix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(moved.strengths, fresh.strengths, rtol=1e-12, atol=1e-12)
    assert np.array_equal(moved.influence_matrix[:40, :40], base.influence_matrix[:40, :40])
    lone = PanelField([b], free_stream=(1.0, 0.2))
    again = lone.moved([tuple(shift)], [vel])
    assert again.influence_matrix is lone.influence_matrix and again._lu is lone._lu
    fresh = PanelField([b + shift], free_stream=(1.0, 0.2), body_velocities=[vel])
    np.testing.assert_allclose(again.strengths, fresh.strengths, rtol=1e-10, atol=1e-12)


def test_world_moves_obstacles_and_detects_a_moving_collision():
    from conftest import paper_scenario

    from flowform.navigation import Status
    from flowform.scenario import scenario_from_dict
    from flowform.world import World

    data = paper_scenario().to_dict()
    data["formation"]["followers"] = []
    start = np.array(data["leader"]["start"][:2])
    # a box 8 m ahead of the leader drives at it at 2 m/s; the leader stands still
    box = start + np.array([8.0, 0.0]) + np.array([[0.0, -1.0], [2.0, -1.0], [2.0, 1.0], [0.0, 1.0]])
    data["obstacles"].append({"name": "box", "points": box.tolist(), "motion": {"type": "velocity",
                                                                                 "velocity": [-2.0, 0.0]}})
    data["robot"]["safety_margin"] = 0.5
    world = World(scenario_from_dict(data, "test"))
    k = len(data["obstacles"]) - 1
    x0 = world.obstacle_states()[k][0]
    for tick in range(400):
        outcome = world.check(tick, Status.RUNNING)
        if outcome.status != Status.RUNNING:
            break
        world.advance([(0.0, 0.0)])
    assert outcome.status == Status.COLLISION and "'box'" in outcome.message
    # the box's front (x = start + 8) meets the robot's disc (r = 0.2) after (8 - 0.2) / 2 = 3.9 s
    assert tick * world.tc == pytest.approx(3.9, abs=0.02)
    assert world.obstacle_states()[k][0] == pytest.approx(x0 - 2.0 * tick * world.tc)


@pytest.mark.slow
def test_the_crossing_scenario_keeps_every_robot_clear_and_the_formation_reforms(tmp_path):
    """A cart crosses the formation's path as it passes: the leader's field goes around it, the
    followers' safety layers take over near it, nobody collides, and the formation re-forms."""
    from pathlib import Path

    from flowform.scenario import load_scenario
    from flowform_cli.runner import run_in_process
    from flowform_protocol.recording import read_recording
    from flowform_protocol.tables import recording_metrics

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "crossing.yaml")
    run_in_process(scenario, tmp_path / "crossing.mcap")
    rec = read_recording(tmp_path / "crossing.mcap")
    m = recording_metrics(rec.scenario, rec.messages)
    assert m["goal_reached"] and m["collisions"] == 0
    margin = scenario.data["safety"]["margin"]
    assert all(r["min_clearance"] > margin - 0.01 for r in m["robots"].values())
    assert max(r["override_fraction"] for r in m["robots"].values()) > 0.0
    kinds = [e["kind"] for e in rec.messages["/events"]]
    assert "safety" in kinds
    assert all(f["rms_distance_error_after_override"] < 0.1 for f in m["followers"].values())


def test_range_sensor_reading_is_the_outline_in_the_body_frame():
    """The world's proximity reading of a robot facing a wall 1 m ahead; none when disabled."""
    from conftest import paper_scenario

    from flowform.scenario import scenario_from_dict
    from flowform_protocol.nodes import WorldNode

    data = paper_scenario().to_dict()
    lead = np.array(data["leader"]["start"])
    follower = lead[:2] + np.array(data["formation"]["followers"][0]["start_offset"])
    heading = data["formation"]["followers"][0]["heading"]
    ahead = follower + 1.0 * np.array([np.cos(heading), np.sin(heading)])
    normal = np.array([-np.sin(heading), np.cos(heading)])
    wall = [list(ahead - 3.0 * normal), list(ahead + 0.2 * normal + 0.0)]
    wall.insert(1, list(ahead - 1.4 * normal))
    data["obstacles"].append({"name": "wall", "points": wall, "closed": False})
    data["robot"]["safety_margin"] = 0.1
    world = WorldNode(scenario_from_dict(data, "test"), "t")
    reading = world.world.proximity()
    assert 2 in reading
    points, velocities = reading[2]
    # the wall crosses the follower's heading 1 m ahead: the nearest point is ~(1, 0) in the body frame
    assert np.min(np.hypot(points[:, 0] - 1.0, points[:, 1])) < 0.05
    assert np.all(velocities == 0.0)
    assert np.all(np.hypot(*points.T) <= data["safety"]["sensing_range"] + 0.2)
    data["safety"]["enabled"] = False
    assert WorldNode(scenario_from_dict(data, "test"), "t").world.proximity() == {}
