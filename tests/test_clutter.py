"""Clutter: overlapping obstacles merge into one body the flow goes around; the ``outline``
model (offset outline) against the analytic cylinder flow; scenario keys of the models."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
from conftest import ROOT

from flowform.geometry import distance_to_edges, inside_polygon, outline_edges, polygons_overlap
from flowform.navigation import build_field, trace_streamline
from flowform.obstacles import build_obstacle
from flowform.obstacles.shapes import OffsetPolygon
from flowform.panel import PanelField
from flowform.random_fields import PAPER_TEAM, random_field
from flowform.scenario import ScenarioError, load_scenario, scenario_from_dict

CLUTTER = ROOT / "scenarios" / "clutter.yaml"


def _blob(center, size, n=10, phase=0.0):
    """An irregular (deterministic) closed outline about ``center``."""
    angles = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    radii = size * (1.0 + 0.25 * np.sin(3.0 * angles) + 0.1 * np.cos(5.0 * angles))
    return (np.asarray(center) + radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])).tolist()


def _pair(model, gap=2.0, **leader):
    """Two rocks 2 m apart (their 2.2 m safety boundaries overlap) and a third far off,
    between a start and a goal on the x axis."""
    return {
        "name": "pair", "obstacle_model": model, "panels_per_obstacle": 16,
        "robot": {"radius": 0.2, "safety_margin": 2.0},
        "flow": {"free_stream": [1.0, 0.1], "source": {"position": [-20.0, 0.0], "strength": 20.0},
                 "sink": {"position": [80.0, 0.0], "strength": 40.0}},
        "obstacles": [{"name": "rock", "points": _blob([30.0, 1.0], 4.0)},
                      {"name": "ridge", "points": _blob([38.0 + gap, -1.0], 4.0, phase=0.3)},
                      {"name": "far", "points": _blob([60.0, 25.0], 3.0)}],
        "leader": {"start": [0.0, 0.0, 0.0], "goal": [80.0, 0.0], **leader},
    }


@pytest.mark.parametrize("model", ["circle", "outline"])
def test_overlapping_obstacles_become_one_body(model):
    scenario = scenario_from_dict(_pair(model), "pair")
    bodies = scenario.obstacles()
    assert [(ob.members, ob.names, ob.model) for ob in bodies] == [
        ((0, 1), ("rock", "ridge"), model), ((2,), ("far",), model)]
    merged = bodies[0]
    assert merged.merged and merged.name == "rock + ridge" and not bodies[1].merged
    # one boundary around both true outlines, with the clearance, panels summed
    assert merged.boundary.shape == (33, 2)
    for part in merged.parts:
        assert np.all(inside_polygon(part.points, merged.boundary[:-1]))
        assert np.min(distance_to_edges(part.points, *outline_edges(merged.boundary[:-1], True))) >= 2.2 - 1e-9
    # the true outlines are kept as given (the world's collision checks use them)
    np.testing.assert_array_equal(merged.parts[1].points, np.array(scenario.data["obstacles"][1]["points"]))


def test_a_merged_body_that_reaches_a_further_obstacle_takes_it_in():
    # rock + ridge touch; the circle enclosing both reaches "cap", which neither reaches alone
    raw = _pair("circle")
    raw["obstacles"][2]["points"] = _blob([35.0, 14.5], 1.0)
    raw["flow"]["sink"]["position"] = raw["leader"]["goal"] = [90.0, 0.0]
    alone = [scenario_from_dict({**raw, "obstacles": [o]}, "one").obstacles()[0] for o in raw["obstacles"]]
    assert polygons_overlap(alone[0].boundary[:-1], alone[1].boundary[:-1])
    assert not any(polygons_overlap(alone[2].boundary[:-1], ob.boundary[:-1]) for ob in alone[:2])
    bodies = scenario_from_dict(raw, "three").obstacles()
    assert [ob.names for ob in bodies] == [("rock", "ridge", "far")]
    assert bodies[0].boundary.shape == (49, 2)


@pytest.mark.parametrize("model", ["circle", "outline"])
def test_no_flow_enters_a_merged_body(model):
    scenario = scenario_from_dict(_pair(model), "pair")
    merged = scenario.obstacles()[0]
    field = build_field(scenario)
    s = field.panel_slices[0]
    normal = np.einsum("ij,ij->i", field.velocity(field.collocation_points[s]), field.normals[s])
    assert np.max(np.abs(normal)) <= 1e-9
    # streamlines from the robots' starts and a fan around them never enter the union's boundary
    goal = np.array(scenario.leader["goal"])
    entered = []
    for dy in np.linspace(-2.0, 2.0, 9):
        line = trace_streamline(field, np.array([0.0, dy]), goal, 1.0, step=0.1, max_length=200.0).points
        assert np.hypot(*(line[-1] - goal)) <= 1.0
        entered.append(int(np.sum(inside_polygon(line, merged.boundary[:-1]))))
    assert entered == [0] * 9


def test_outline_model_converges_to_the_cylinder_flow():
    # a circular outline of radius a, offset by the clearance c: the cylinder of radius a + c
    a, c, u = 3.0, 1.2, 1.3
    center = np.array([1.0, -0.5])
    angles = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    outline = center + a * np.column_stack([np.cos(angles), np.sin(angles)])
    radius = a + c
    r, t = np.meshgrid(np.linspace(1.5, 3.0, 7) * radius, np.linspace(0.0, 2.0 * np.pi, 90, endpoint=False))
    z = (r * np.exp(1j * t)).ravel()
    w = u * (1.0 - radius**2 / z**2)  # u - i v of the non-lifting cylinder
    errors = []
    for n in (16, 32, 64, 128):
        ob = build_obstacle(outline, True, n, c, model="outline")
        assert isinstance(ob.fit, OffsetPolygon) and ob.fit.offset == c
        nodes = np.linalg.norm(ob.boundary[:-1] - center, axis=1)
        # the N-gon's edges keep the clearance: vertices at (a + c) / cos(pi / N)
        np.testing.assert_allclose(nodes, radius / np.cos(np.pi / n), rtol=2e-5)
        field = PanelField([ob.boundary], free_stream=(u, 0.0))
        vel = field.velocity(np.column_stack([z.real + center[0], z.imag + center[1]]))
        errors.append(float(np.max(np.hypot(vel[:, 0] - w.real, vel[:, 1] + w.imag))))
    ratios = [e0 / e1 for e0, e1 in itertools.pairwise(errors)]
    assert all(1.7 <= q <= 2.3 for q in ratios), (errors, ratios)  # first order in 1/N
    assert errors[-1] < 0.01 * u


@pytest.mark.parametrize("closed", [True, False])
def test_outline_model_no_flow_through_its_collocation_points(closed):
    pts = np.array(_blob([5.0, 2.0], 3.0, n=14))
    ob = build_obstacle(pts, closed, 40, 1.5, model="outline")
    field = PanelField([ob.boundary], free_stream=(0.8, -0.3), sources=[((-20.0, 0.0), 10.0)])
    normal = np.einsum("ij,ij->i", field.velocity(field.collocation_points), field.normals)
    assert np.max(np.abs(normal)) <= 1e-10
    # panels by arc length: equal arcs of the offset, so chords equal but where a chord cuts a
    # concave corner of the offset (by how much depends on where the stations fall: the open
    # wall's caps meet in a notch)
    lengths = np.linalg.norm(np.diff(ob.boundary, axis=0), axis=1)
    assert np.median(np.abs(lengths / np.median(lengths) - 1.0)) < 0.01
    assert lengths.min() > 0.75 * np.median(lengths)
    assert np.sum(lengths < 0.95 * np.median(lengths)) <= 3


def test_start_or_goal_inside_a_merged_boundary_is_refused():
    # the circle model's merged N-gon around both rocks covers a point beside the gap that
    # neither rock's own boundary covers
    raw = _pair("circle")
    alone = scenario_from_dict({**raw, "obstacles": raw["obstacles"][:1]}, "alone")
    point = [34.0, 9.5]
    assert not inside_polygon(np.array([point]), alone.obstacles()[0].boundary[:-1])[0]
    for key in ("start", "goal"):
        bad = copy.deepcopy(raw)
        bad["leader"][key] = point + ([0.0] if key == "start" else [])
        with pytest.raises(ScenarioError) as info:
            scenario_from_dict(bad, "pair.yaml")
        message = str(info.value)
        assert "\n" not in message
        assert message.startswith(f"pair.yaml: leader.{key}: point (34, 9.5) lies inside the merged safety "
                                  "boundary of obstacles[0] + obstacles[1] ('rock + ridge')")


def test_model_keys_are_normalised_only_where_they_differ():
    raw = _pair("outline")
    raw["obstacles"][2]["model"] = "circle"
    raw["obstacles"][0]["model"] = "outline"  # the default: dropped
    scenario = scenario_from_dict(raw, "mixed")
    data = scenario.to_dict()
    assert data["obstacle_model"] == "outline"
    assert ["model" in o for o in data["obstacles"]] == [False, False, True]
    assert [ob.model for ob in scenario.obstacles()] == ["outline", "circle"]
    # the paper scenario gains no key: its recordings stay as they were
    paper = load_scenario(ROOT / "scenarios" / "paper.yaml").to_dict()
    assert "obstacle_model" not in paper and all("model" not in o for o in paper["obstacles"])


def test_random_fields_are_seeded_valid_and_cluttered():
    paper = load_scenario(ROOT / "scenarios" / "paper.yaml").to_dict()
    for key in ("robot", "estimator"):
        assert {k: paper[key][k] for k in PAPER_TEAM[key]} == pytest.approx(PAPER_TEAM[key])
    assert random_field(3) == random_field(3)
    counts, merged = set(), 0
    for seed in range(12):
        raw = random_field(seed, model="outline")
        scenario = scenario_from_dict(raw, f"seed {seed}")
        assert 1 <= len(raw["obstacles"]) <= 4
        counts.add(len(raw["obstacles"]))
        merged += any(ob.merged for ob in scenario.obstacles())
        # the free stream points at the goal, the source sits behind the start
        goal, stream = np.array(raw["leader"]["goal"]), np.array(raw["flow"]["free_stream"])
        assert goal[0] * stream[1] - goal[1] * stream[0] == pytest.approx(0.0, abs=1e-9) and goal @ stream > 0.0
        assert np.array(raw["flow"]["source"]["position"]) @ goal < 0.0
    assert len(counts) >= 3 and merged >= 3


def test_clutter_scenario_merges_several_obstacles():
    scenario = load_scenario(CLUTTER)
    bodies = scenario.obstacles()
    assert 5 <= len(scenario.data["obstacles"]) <= 8
    assert sum(ob.merged for ob in bodies) >= 2
    assert sorted(k for ob in bodies for k in ob.members) == list(range(len(scenario.data["obstacles"])))


@pytest.mark.slow
def test_clutter_run_reaches_the_goal_without_collision(tmp_path):
    from flowform_cli.report import report_metrics
    from flowform_cli.runner import run_in_process
    from flowform_protocol.recording import read_recording

    result = run_in_process(load_scenario(CLUTTER), tmp_path / "clutter.mcap")
    metrics = report_metrics(read_recording(result.path))
    assert metrics["goal_reached"], metrics["outcome_message"]
    assert metrics["collisions"] == 0 and metrics["min_clearance"] > 0.0
