"""The artificial potential field baseline (flowform/apf.py): its gradient, its local minima,
and the leader that drives it with the panel leader's tracking law."""

from __future__ import annotations

import numpy as np
import pytest

from flowform.agents import LeaderAgent
from flowform.apf import ApfParams, PotentialField, descend
from flowform.navigation import Status
from flowform.random_fields import random_field
from flowform.scenario import APF_DEFAULTS, ScenarioError, scenario_from_dict
from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.recording import read_recording

PARAMS = ApfParams(**APF_DEFAULTS)


def square(center: tuple[float, float], half: float) -> np.ndarray:
    cx, cy = center
    ring = np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])
    return np.vstack([ring, ring[:1]])


def test_velocity_is_minus_the_gradient_of_the_potential():
    field = PotentialField((20.0, 0.0), [square((8.0, 0.5), 1.5), square((12.0, -3.0), 1.0)], PARAMS)
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(0, 25, 400), rng.uniform(-8, 8, 400)])
    # keep points off the bodies and off the kinks (rho_0, d*, nearest-edge switches are C^1 anyway)
    rho = np.array([np.hypot(*(points - np.array(c)).T) for c in [(8.0, 0.5), (12.0, -3.0)]]).min(axis=0)
    points = points[rho > 3.0]
    h = 1e-6
    grad = np.column_stack([(field.potential(points + [h, 0]) - field.potential(points - [h, 0])) / (2 * h),
                            (field.potential(points + [0, h]) - field.potential(points - [0, h])) / (2 * h)])
    assert np.allclose(field.velocity(points), -grad, atol=1e-5)
    # and the attraction alone: conic beyond d* (pull k_att d* towards the goal), quadratic within
    far = PotentialField((0.0, 0.0), [], PARAMS)
    assert np.allclose(far.velocity(np.array([30.0, 0.0])), [-PARAMS.attractive_gain * PARAMS.attractive_range, 0])
    assert np.allclose(far.velocity(np.array([0.0, 2.0])), [0.0, -2.0 * PARAMS.attractive_gain])


def test_repulsion_is_khatib_s_and_vanishes_beyond_the_influence_distance():
    field = PotentialField((100.0, 0.0), [square((0.0, 0.0), 1.0)], PARAMS)
    alone = PotentialField((100.0, 0.0), [], PARAMS)  # the attraction only
    for rho in (0.5, 1.0, 2.0, 3.9):
        p = np.array([0.0, 1.0 + rho])
        push = field.velocity(p) - alone.velocity(p)
        expected = PARAMS.repulsive_gain * (1 / rho - 1 / PARAMS.influence) / rho**2
        assert push[1] == pytest.approx(expected, rel=1e-9) and abs(push[0]) < 1e-12
    p = np.array([0.0, 1.0 + 4.1])
    assert np.array_equal(field.velocity(p), alone.velocity(p))


def test_a_pocket_facing_the_goal_is_a_local_minimum_and_a_lone_square_is_not():
    """A U-shaped pocket (three walls around the line to the goal) traps the descent; with one
    diamond in the way (a corner towards the start) the descent slides round it to the goal.
    (A flat face square to the goal line would hold a minimum too: along it the push does not
    change, and the pull draws the point to the goal line.)"""
    goal = (30.0, 0.0)
    pocket = [square((10.0, y), 1.0) for y in (-4.0, -2.0, 0.0, 2.0, 4.0)] + [
        square((x, y), 1.0) for x in (6.0, 8.0) for y in (-4.0, 4.0)]
    path, trapped = descend(PotentialField(goal, pocket, PARAMS), np.array([0.0, 0.0]), 1.0, 1.0)
    assert trapped and path[-1][0] < 10.0 and np.hypot(*(path[-1] - goal)) > 10.0
    diamond = np.array([[8.0, 0.3], [10.0, -1.7], [12.0, 0.3], [10.0, 2.3], [8.0, 0.3]])
    path, trapped = descend(PotentialField(goal, [diamond], PARAMS), np.array([0.0, 0.0]), 1.0, 1.0)
    assert not trapped and np.hypot(*(path[-1] - goal)) <= 1.0


def pocket_scenario(planner: str) -> dict:
    walls = [[[9.0, y - 1.0], [11.0, y - 1.0], [11.0, y + 1.0], [9.0, y + 1.0]] for y in (-6.0, -3.0, 0.0, 3.0, 6.0)]
    walls += [[[x - 1.0, y - 1.0], [x + 1.0, y - 1.0], [x + 1.0, y + 1.0], [x - 1.0, y + 1.0]]
              for x in (4.0, 7.0) for y in (-6.0, 6.0)]
    return {"name": "pocket", "tc": 0.05, "duration": 120.0, "obstacle_model": "outline",
            "robot": {"radius": 0.2, "safety_margin": 0.5},
            "flow": {"free_stream": {"speed": 1.0, "toward": "goal"},
                     "source": {"position": [-20.0, 0.0], "strength": 20.0},
                     "sink": {"position": [40.0, 0.0], "strength": 40.0}},
            "leader": {"start": [0.0, 3.0, 0.0], "goal": [40.0, 0.0], "planner": planner},
            "obstacles": [{"points": w} for w in walls]}


def test_the_apf_leader_ends_in_a_named_local_minimum_and_the_panel_leader_gets_out(tmp_path):
    """The same pocket, the same tracking law: APF is trapped, detected and named (not a
    time-out); the panel leader's streamline leads out of the pocket."""
    apf = run_in_process(scenario_from_dict(pocket_scenario("apf")), tmp_path / "apf.mcap")
    assert apf.outcome.status == Status.LOCAL_MINIMUM, apf.outcome.message
    assert "local minimum" in apf.outcome.message
    assert apf.outcome.tick * 0.05 < 60.0  # found long before the 120 s time-out
    panel = run_in_process(scenario_from_dict(pocket_scenario("panel")), tmp_path / "panel.mcap")
    assert panel.outcome.status == Status.ARRIVED, panel.outcome.message
    events = read_recording(tmp_path / "apf.mcap").messages[topics.EVENTS]
    assert events[-1]["kind"] == "local_minimum"


def test_the_apf_leader_uses_the_same_tracking_law_as_the_panel_leader():
    """With the field swapped in, LeaderAgent's command is the navigation law on F = -grad U."""
    raw = random_field(4)
    raw["leader"]["planner"] = "apf"
    scenario = scenario_from_dict(raw)
    agent = LeaderAgent(scenario)
    pose = np.array([3.0, 1.0, 0.4])
    cmd = agent.step(pose)
    f = agent.plan.field.velocity(pose[:2])
    error = np.arctan2(f[1], f[0]) - pose[2]
    assert cmd.status == Status.RUNNING
    assert cmd.omega == pytest.approx(np.clip(3.0 * error, -1.5, 1.5))
    assert cmd.v == pytest.approx(min(np.hypot(*f), 1.0) * max(np.cos(error), 0.0))
    # the repulsion comes from the same inflated bodies the panel method sees
    assert [b.tolist() for b in agent.plan.field.bodies] == [b.boundary.tolist() for b in scenario.obstacles()]


def test_planner_keys_are_validated_and_kept_only_for_apf():
    raw = random_field(1)
    assert "planner" not in scenario_from_dict(raw).data["leader"]  # panel scenarios normalise as before
    raw["leader"]["planner"] = "apf"
    data = scenario_from_dict(raw).data["leader"]
    assert data["planner"] == "apf" and data["apf"] == APF_DEFAULTS
    raw["leader"]["planner"] = "apff"
    with pytest.raises(ScenarioError, match=r"leader.planner: unknown planner 'apff' \(did you mean 'apf'\?\)"):
        scenario_from_dict(raw)
    raw["leader"].update(planner="apf", apf={"influence": -1})
    with pytest.raises(ScenarioError, match=r"leader.apf.influence: must be > 0"):
        scenario_from_dict(raw)
    raw["leader"].update(planner="apf", apf={"rho0": 1})
    with pytest.raises(ScenarioError, match=r"leader.apf.rho0: unknown key"):
        scenario_from_dict(raw)
    raw["leader"].update(planner="panel", apf={"influence": 2})
    with pytest.raises(ScenarioError, match=r"leader.apf: needs leader.planner: apf"):
        scenario_from_dict(raw)


@pytest.mark.slow
def test_flowform_run_with_apf_warns_that_the_preflight_does_not_apply_and_ends_in_the_minimum(tmp_path):
    import subprocess
    import sys

    import yaml

    path = tmp_path / "pocket.yaml"
    path.write_text(yaml.safe_dump(pocket_scenario("apf")))
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(path), "--bus", "none",
                           "--out", str(tmp_path / "p.mcap")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "leader.planner: apf: the pre-flight check traces the panel leader's streamline only" in proc.stderr
    assert "local_minimum - leader trapped in a local minimum of the potential field" in proc.stdout
    replay = subprocess.run([sys.executable, "-m", "flowform_cli.main", "replay", str(tmp_path / "p.mcap"), "--check"],
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0 and "bit for bit" in replay.stdout, replay.stdout + replay.stderr
