"""Scenario files (flowform.scenario): the paper file, one-line errors, angles and overrides."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flowform.conventions import wrap
from flowform.scenario import DEFAULTS, ScenarioError, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"


@pytest.fixture(scope="module")
def paper_raw():
    return yaml.safe_load(PAPER.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def paper():
    return load_scenario(PAPER)


# -- the paper's scenario ---------------------------------------------------------------------

def test_paper_values(paper, paper_raw):
    flow = paper.flow
    assert flow["source"]["strength"] == 20.0
    assert flow["source"]["position"] == [-40.0, -10.0]
    assert flow["sink"]["strength"] == 40.0
    assert flow["sink"]["position"] == [60.0, 60.0]
    assert paper.leader["goal"] == flow["sink"]["position"]  # the sink sits at the goal
    assert paper.leader["start"][:2] == [-20.0, -10.0]
    assert paper.leader["start"][2] == pytest.approx(math.pi / 5)  # Eq. 24: all robots head pi/5
    assert paper.data["panels_per_obstacle"] == 10
    assert len(paper.data["obstacles"]) == 2
    for ob in paper.data["obstacles"]:
        assert len(ob["points"]) == 10
        assert ob["closed"] is True
    assert isinstance(paper_raw["seed"], int) and paper.seed == paper_raw["seed"]
    assert isinstance(paper_raw["tc"], float) and paper.tc == paper_raw["tc"] > 0
    assert paper.n_robots == 3
    assert paper.max_ticks == round(paper.duration / paper.tc)


def test_paper_obstacles_and_start_poses(paper):
    obstacles = paper.obstacles()
    assert [ob.boundary.shape for ob in obstacles] == [(11, 2), (11, 2)]
    assert paper.clearance == pytest.approx(paper.robot_radius + paper.data["robot"]["safety_margin"])
    poses = paper.start_poses()
    offsets = [f["start_offset"] for f in paper.data["formation"]["followers"]]
    np.testing.assert_allclose(poses[1:, :2] - poses[0, :2], offsets)
    np.testing.assert_allclose(poses[:, 2], math.pi / 5)  # followers default to the leader's heading


def test_defaults_are_filled_in(paper_raw):
    raw = copy.deepcopy(paper_raw)
    del raw["leader"]["max_speed"], raw["estimator"]
    data = scenario_from_dict(raw).to_dict()
    assert data["leader"]["max_speed"] == DEFAULTS["leader"]["max_speed"]
    assert data["leader"]["stagnation_speed"] == DEFAULTS["leader"]["stagnation_speed"]
    assert data["estimator"] == DEFAULTS["estimator"]


# -- bad files: one ScenarioError line naming the file, the key and the problem ---------------

def _set(path, value):
    def mutate(d):
        *parents, last = path
        for key in parents:
            d = d[key]
        d[last] = value
    return mutate


def _delete(path):
    def mutate(d):
        *parents, last = path
        for key in parents:
            d = d[key]
        del d[last]
    return mutate


def _centroid(k):
    def mutate(d, field):
        pts = np.array(d["obstacles"][k]["points"])
        x, y = pts.mean(axis=0)
        if field == "start":
            d["leader"]["start"] = [float(x), float(y), 0.0]
        else:
            d["leader"]["goal"] = [float(x), float(y)]
    return mutate


BAD = {
    # case: (mutation of paper.yaml's dict, key path in the message, what is wrong)
    "too few points": (lambda d: d["obstacles"][0].update(points=d["obstacles"][0]["points"][:2]),
                       "obstacles[0].points", "at least 3 points"),
    "nan point": (_set(("obstacles", 1, "points", 3, 1), float("nan")), "obstacles[1].points[3][1]",
                  "finite"),
    "negative source": (_set(("flow", "source", "strength"), -20.0), "flow.source.strength", ">= 0"),
    "unknown top key": (_set(("panels_per_obstacles",), 12), "panels_per_obstacles",
                        "did you mean 'panels_per_obstacle'"),
    "unknown nested key": (_set(("leader", "max_sped"), 1.0), "leader.max_sped", "did you mean 'max_speed'"),
    "unknown key, no hint": (_set(("flow", "wind"), [1.0, 0.0]), "flow.wind", "unknown key"),
    "missing top key": (_delete(("flow",)), "flow", "missing required key"),
    "missing nested key": (_delete(("leader", "goal")), "leader.goal", "missing required key"),
    "missing sink": (_delete(("flow", "sink")), "flow.sink", "missing required key"),
    "start in obstacle": (lambda d: _centroid(0)(d, "start"), "leader.start", "inside obstacles[0]"),
    "goal in obstacle": (lambda d: _centroid(1)(d, "goal"), "leader.goal", "inside obstacles[1]"),
    "string tc": (_set(("tc",), "fast"), "tc", "expected a number"),
    "boolean seed": (_set(("seed",), True), "seed", "expected a number"),
    "negative duration": (_set(("duration",), -1.0), "duration", "> 0"),
    "collinear closed outline": (_set(("obstacles", 0, "points"), [[0, 0], [1, 1], [2, 2], [3, 3]]),
                                 "obstacles[0].points", "collinear"),
    "bearing 0": (_set(("formation", "followers", 0, "bearing"), 0), "formation.followers[0].bearing",
                  "abeam"),
    "bearing pi": (_set(("formation", "followers", 1, "bearing"), "pi"), "formation.followers[1].bearing",
                   "abeam"),
    "bearing -pi": (_set(("formation", "followers", 1, "bearing"), -math.pi),
                    "formation.followers[1].bearing", "abeam"),
    "bad angle": (_set(("formation", "followers", 0, "bearing"), "7pie"), "formation.followers[0].bearing",
                  "cannot read angle '7pie'"),
    "lone dot angle": (_set(("leader", "start", 2), ".pi"), "leader.start[2]", "cannot read angle"),
    "one panel": (_set(("panels_per_obstacle",), 1), "panels_per_obstacle", "at least 3 panels"),
    "two panels on one obstacle": (_set(("obstacles", 0, "panels"), 2), "obstacles[0].panels",
                                   "at least 3 panels"),
    "unknown obstacle model": (_set(("obstacles", 1, "model"), "outlines"), "obstacles[1].model",
                               "unknown obstacle model 'outlines' (did you mean 'outline'?); known: circle, outline"),
    "unknown default model": (_set(("obstacle_model",), "circel"), "obstacle_model", "did you mean 'circle'?"),
    "model not a name": (_set(("obstacles", 0, "model"), 3), "obstacles[0].model", "expected an obstacle model"),
}


def _check_message(message, path, key_path, phrase):
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert f": {key_path}: " in message
    assert phrase in message


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_gives_one_line_error(case, paper_raw, tmp_path):
    mutate, key_path, phrase = BAD[case]
    data = copy.deepcopy(paper_raw)
    mutate(data)
    path = tmp_path / "bad.yaml"
    text = yaml.safe_dump(data, sort_keys=False)
    if case == "nan point":
        assert ".nan" in text
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _check_message(str(info.value), path, key_path, phrase)


def test_the_unmodified_dump_loads(paper_raw, tmp_path):
    # the control for the cases above: the round trip through yaml alone is fine
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump(paper_raw, sort_keys=False), encoding="utf-8")
    assert load_scenario(path).to_dict() == load_scenario(PAPER).to_dict()


@pytest.mark.parametrize(("text", "phrase"), [
    ("name: paper\nflow: [1, 2\n", "not valid YAML at line"),
    ("name: [unclosed\n  tc: 0.01\n", "not valid YAML"),
    ("", "(top level): file is empty"),
    ("# only a comment\n", "(top level): file is empty"),
    ("- 1\n- 2\n", "(top level): expected a mapping"),
])
def test_unreadable_files(text, phrase, tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert phrase in message


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.yaml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: cannot read")


# -- angles -----------------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "radians"), [
    ("7pi/4", 7 * math.pi / 4),
    ("-pi/4", -math.pi / 4),
    ("3*pi/2", 3 * math.pi / 2),
    ("pi/5", math.pi / 5),
    ("-pi", -math.pi),
    ("0.5pi", 0.5 * math.pi),
    (" 2 * pi / 3 ", 2 * math.pi / 3),
    ("+pi/2", math.pi / 2),
    (1.25, 1.25),
])
def test_leader_heading_angles(text, radians, paper_raw):
    raw = copy.deepcopy(paper_raw)
    raw["leader"]["start"][2] = text
    heading = scenario_from_dict(raw).leader["start"][2]
    assert abs(wrap(heading - radians)) <= 1e-15


@pytest.mark.parametrize(("text", "radians"), [
    ("7pi/4", 7 * math.pi / 4),
    ("-pi/4", -math.pi / 4),
    ("3*pi/2", 3 * math.pi / 2),
])
def test_follower_bearing_angles(text, radians, paper_raw):
    raw = copy.deepcopy(paper_raw)
    raw["formation"]["followers"][0]["bearing"] = text
    bearing = scenario_from_dict(raw).followers[0].bearing
    assert abs(wrap(bearing - radians)) <= 1e-15


@pytest.mark.parametrize("text", ["7pie", "pi/0", "7pi/4pi", "pi pi", "seven pi", "1e3pi", "", "deg"])
def test_bad_angles_rejected(text, paper_raw):
    raw = copy.deepcopy(paper_raw)
    raw["formation"]["followers"][0]["bearing"] = text
    with pytest.raises(ScenarioError, match=r"formation\.followers\[0\]\.bearing: cannot read angle"):
        scenario_from_dict(raw, "test")


# -- overrides and round trip -----------------------------------------------------------------

@pytest.mark.parametrize("n", [0, 1, 2, 3, 6])
def test_with_overrides_followers(paper, n):
    from flowform.kinematics import relative_state

    specs = paper.data["formation"]["followers"]
    more = paper.with_overrides(followers=n)
    assert more.n_robots == n + 1
    got = more.data["formation"]["followers"]
    assert got[: min(n, 2)] == specs[: min(n, 2)]
    poses = more.start_poses()
    for k in range(2, n):
        extra = got[k]
        # the last spec repeats, except where the robot starts ...
        assert {key: v for key, v in extra.items() if key not in ("start_offset", "heading")} == \
            {key: v for key, v in specs[-1].items() if key not in ("start_offset", "heading")}
        # ... which is its desired slot behind its own leader, at twice the desired distance
        rho, phi, alpha = relative_state(poses[k], poses[k + 1])  # spec k is robot k + 2
        assert rho == pytest.approx(2.0 * extra["distance"])
        assert phi == pytest.approx(extra["bearing"])
        assert alpha == pytest.approx(0.0, abs=1e-12)
    rest = {key: v for key, v in more.to_dict().items() if key != "formation"}
    assert rest == {key: v for key, v in paper.to_dict().items() if key != "formation"}


def test_with_overrides_single_follower_queues_behind_the_leader(paper_raw):
    from flowform.kinematics import relative_state

    raw = copy.deepcopy(paper_raw)
    raw["formation"]["followers"] = raw["formation"]["followers"][1:]  # one queue follower, 3pi/2
    more = scenario_from_dict(raw).with_overrides(followers=3)
    poses = more.start_poses()
    for i in (2, 3):
        rho, phi, _ = relative_state(poses[i - 1], poses[i])
        assert rho == pytest.approx(1.8) and phi == pytest.approx(-np.pi / 2)


def test_with_overrides_duration(paper):
    assert paper.with_overrides(duration=5.0).max_ticks == 500


def test_with_overrides_errors(paper, paper_raw):
    with pytest.raises(ScenarioError, match="must be >= 0"):
        paper.with_overrides(followers=-1)
    raw = copy.deepcopy(paper_raw)
    raw["formation"]["followers"] = []
    with pytest.raises(ScenarioError, match="no follower to repeat"):
        scenario_from_dict(raw).with_overrides(followers=2)


def test_with_overrides_seed_changes_only_the_seed(paper):
    other = paper.with_overrides(seed=3)
    assert other.seed == 3
    expected = paper.to_dict()
    expected["seed"] = 3
    assert other.to_dict() == expected
    assert paper.seed == 7  # the original is untouched


def test_to_dict_round_trip(paper):
    data = paper.to_dict()
    again = scenario_from_dict(data, "again").to_dict()
    assert again == data
    data["leader"]["goal"][0] = 1234.0  # to_dict is a copy
    assert paper.leader["goal"][0] == 60.0
