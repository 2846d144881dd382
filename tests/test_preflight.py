"""The aimed free stream (flowform.scenario) and the pre-flight check (flowform.preflight): a
leader that cannot reach the goal is refused in seconds, with the cause and the fix."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import PAPER, ROOT, paper_scenario, strict_json

from flowform.agents import LeaderAgent
from flowform.preflight import (
    MISSES_GOAL,
    REACHES_GOAL,
    SINK,
    STAGNATION,
    TOO_SLOW,
    PreflightError,
    catching_strength,
    preflight,
    require_reachable,
)
from flowform.scenario import ScenarioError, load_scenario, scenario_from_dict
from flowform_cli.bench import goal_due_east
from flowform_cli.cosim import free_port


def _with(scenario_dict: dict, **flow: object) -> dict:
    data = {**scenario_dict, "flow": {**scenario_dict["flow"], **flow}}
    return data


def _write(tmp_path: Path, data: dict, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


# -- the aimed free stream ------------------------------------------------------------------

def test_aimed_free_stream_is_the_vector_from_the_start_towards_the_target():
    paper = load_scenario(PAPER).to_dict()
    start, goal = paper["leader"]["start"][:2], paper["leader"]["goal"]
    gap = math.hypot(goal[0] - start[0], goal[1] - start[1])  # (80, 70) from the start
    cases = {
        "toward goal": ({"speed": 1.0, "toward": "goal"},
                        [(goal[0] - start[0]) / gap, (goal[1] - start[1]) / gap]),
        "toward a point": ({"speed": 2.0, "toward": [start[0] + 3.0, start[1] - 4.0]}, [1.2, -1.6]),
        "heading": ({"speed": 0.5, "heading": "3pi/4"}, [-0.5 / math.sqrt(2), 0.5 / math.sqrt(2)]),
    }
    for case, (spec, expected) in cases.items():
        scenario = scenario_from_dict(_with(paper, free_stream=spec), case)
        stream = scenario.flow["free_stream"]
        assert isinstance(stream, list) and stream == pytest.approx(expected, rel=1e-12, abs=1e-15), case
        assert math.hypot(*stream) == pytest.approx(spec["speed"], rel=1e-12)
        # the normalised form is plain [u, v]: it reloads to itself (what recordings embed)
        assert scenario_from_dict(scenario.to_dict(), case).to_dict() == scenario.to_dict()
    # the paper's own stream is within half a degree of the aimed one
    aimed = scenario_from_dict(_with(paper, free_stream={"speed": 1.0, "toward": "goal"}), "aimed")
    angle = math.atan2(*aimed.flow["free_stream"][::-1]) - math.atan2(0.66, 0.75)
    assert abs(angle) < math.radians(0.5)


@pytest.mark.parametrize(("spec", "key", "phrase"), [
    ({"speed": 1.0}, "flow.free_stream", "needs toward"),
    ({"speed": 1.0, "toward": "goal", "heading": 0.0}, "flow.free_stream", "not both"),
    ({"toward": "goal"}, "flow.free_stream.speed", "missing required key"),
    ({"speed": 0.0, "toward": "goal"}, "flow.free_stream.speed", "> 0"),
    ({"speed": 1.0, "toward": "gaol"}, "flow.free_stream.toward", "expected goal or an [x, y] point"),
    ({"speed": 1.0, "toward": [1.0]}, "flow.free_stream.toward", "list of 2 numbers"),
    ({"speed": 1.0, "towards": "goal"}, "flow.free_stream.towards", "did you mean 'toward'"),
    ({"speed": 1.0, "heading": "north"}, "flow.free_stream.heading", "cannot read angle"),
    ({"speed": 1.0, "toward": [-20.0, -10.0]}, "flow.free_stream.toward", "the leader's start"),
    ("fast", "flow.free_stream", "expected [u, v] or {speed: S, toward: goal}"),
])
def test_bad_aimed_free_stream_gives_one_line_naming_the_key(spec, key, phrase, tmp_path):
    path = _write(tmp_path, _with(yaml.safe_load(PAPER.read_text()), free_stream=spec))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: {key}: ") and phrase in message, message


# -- the pre-flight check --------------------------------------------------------------------

def test_paper_passes_and_its_trace_is_the_leaders_plan():
    scenario = load_scenario(PAPER)
    check = require_reachable(scenario)
    assert check.ok and check.cause == REACHES_GOAL and not check.refused
    assert "\n" not in check.message and "reaches the goal" in check.message
    assert check.closest_approach <= scenario.leader["capture_radius"]
    # The run arrives at t = 116.2 s (README, Results): the estimate from the path length and
    # min(|V|, max_speed) is within a second of it.
    assert check.time_needed == pytest.approx(116.2, abs=1.0)
    assert check.streamline.length == pytest.approx(0.25 * (len(check.streamline.points) - 1), rel=1e-3)
    own = LeaderAgent(scenario).plan
    assert np.array_equal(check.plan.streamline, own.streamline)
    assert np.array_equal(check.plan.field.strengths, own.field.strengths)


def test_goal_due_east_with_the_papers_stream_is_refused_naming_cause_and_fix():
    east = goal_due_east(load_scenario(PAPER))
    start = time.perf_counter()
    check = preflight(east)
    assert time.perf_counter() - start < 3.0
    assert check.cause == MISSES_GOAL and check.refused and check.plan is None
    message = check.message
    assert "\n" not in message and message.startswith(f"{east.origin}: flow.free_stream: ")
    assert f"passes {check.closest_approach:.1f} m from the goal" in message
    # the cause: the sink of strength 40 in a stream of 1 m/s swallows a stream 40 m wide
    assert "sink swallows a stream only strength / speed = 40 / 0.999 = 40.0 m wide" in message
    assert check.closest_approach > 20.0
    # the fixes, and each of them works
    assert "flow.free_stream: {speed: 0.999, toward: goal}" in message
    needed = int(re.search(r"raise flow\.sink\.strength to > (\d+)", message).group(1))
    data = east.to_dict()
    assert preflight(scenario_from_dict(_with(data, free_stream={"speed": 1.0, "toward": "goal"}))).ok
    raised = _with(data, sink={**data["flow"]["sink"], "strength": float(needed)})
    assert preflight(scenario_from_dict(raised)).ok
    with pytest.raises(PreflightError) as info:
        require_reachable(east)
    assert isinstance(info.value, ScenarioError) and str(info.value) == message


def test_catching_strength_is_the_rankine_dividing_streamline():
    """mu > 2 pi U r sin(theta) / theta; upstream on the axis any sink catches, downstream the
    pull mu / (2 pi r) must beat U, and far upstream off the axis it is 2 U h."""
    sink, stream = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    assert catching_strength(stream, sink, np.array([-10.0, 0.0])) == pytest.approx(0.0, abs=1e-12)
    assert catching_strength(stream, sink, np.array([10.0, 0.0])) == pytest.approx(2.0 * math.pi * 2.0 * 10.0)
    assert catching_strength(stream, sink, np.array([-1e7, 3.0])) == pytest.approx(2.0 * 2.0 * 3.0, rel=1e-5)


def test_stagnation_point_is_found_and_named():
    # Source behind the start, sink at the goal, free stream blowing from the goal back to the
    # start: on the axis the stream beats the source's and the sink's pull at about x = -5.2.
    opposed = {"name": "opposed", "obstacles": [], "leader": {"start": [0.0, 0.0, 0.0], "goal": [60.0, 0.0]},
               "flow": {"free_stream": [-0.8, 0.0], "source": {"position": [-10.0, 0.0], "strength": 20.0},
                        "sink": {"position": [60.0, 0.0], "strength": 40.0}}}
    check = preflight(scenario_from_dict(opposed, "opposed.yaml"))
    assert check.cause == STAGNATION and check.refused
    x, y = check.streamline.points[-1]
    # stagnation on the axis: 20 / (2 pi (x + 10)) + 40 / (2 pi (60 - x)) = 0.8
    t = np.linspace(-9.9, 0.0, 100_000)
    root = t[np.argmax(20.0 / (2 * np.pi * (t + 10.0)) + 40.0 / (2 * np.pi * (60.0 - t)) < 0.8)]
    assert abs(x - root) < 0.25 and y == pytest.approx(0.0, abs=1e-9)
    assert "opposed.yaml: flow.free_stream: the streamline from the start ends at a stagnation point at (-5.2, 0.0), " \
           "65.2 m from the goal" in check.message
    assert "toward: goal}" in check.message and "raise flow.sink.strength to > 328" in check.message
    # ... and the fixes work
    assert preflight(scenario_from_dict(_with(opposed, free_stream={"speed": 0.8, "toward": "goal"}))).ok
    assert preflight(scenario_from_dict(_with(opposed, sink={"position": [60.0, 0.0], "strength": 329.0}))).ok


def test_rankine_half_body_stagnates_at_its_nose():
    # A source of strength 2 pi in a unit stream: V = 0 exactly at (-1, 0) (test_navigation).
    rankine = {"obstacles": [], "leader": {"start": [-6.0, 0.0, 0.0], "goal": [10.0, 0.0]},
               "flow": {"free_stream": [1.0, 0.0], "source": {"position": [0.0, 0.0], "strength": 2.0 * np.pi},
                        "sink": {"position": [500.0, 0.0], "strength": 0.0}}}
    check = preflight(scenario_from_dict(rankine, "rankine"))
    assert check.cause == STAGNATION
    assert check.streamline.points[-1] == pytest.approx([-1.0, 0.0], abs=0.25)
    assert "move flow.source.position behind the start" in check.message
    assert "put the sink at the goal (flow.sink.position: [10, 0])" in check.message


def test_sink_away_from_the_goal():
    data = load_scenario(PAPER).to_dict()
    check = preflight(scenario_from_dict(_with(data, sink={"position": [40.0, 55.0], "strength": 40.0}), "off"))
    assert check.cause == SINK and check.refused
    assert check.message.startswith("off: flow.sink.position: the streamline ends in the sink at (40, 55)")
    assert check.message.endswith("put the sink at the goal (flow.sink.position: [60, 60])")


def test_too_short_a_duration_is_a_warning_not_a_refusal():
    check = require_reachable(paper_scenario(duration=5.0))  # a short run on purpose: allowed
    assert check.cause == TOO_SLOW and not check.ok and not check.refused
    assert ": duration: " in check.message and "about 116 s, more than duration = 5 s" in check.message
    assert "raise duration to > 128" in check.message
    assert check.plan is not None  # it reached the goal: it is the leader's plan


# -- the command line and the world service --------------------------------------------------

def _one_line_refusal(proc: subprocess.CompletedProcess, elapsed: float) -> str:
    assert proc.returncode == 2, proc.stderr
    assert elapsed < 10.0
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    return proc.stderr


@pytest.mark.parametrize("bus", ["none", "zenoh"])
def test_flowform_run_refuses_the_goal_due_east_in_seconds(bus, tmp_path):
    path = _write(tmp_path, goal_due_east(load_scenario(PAPER)).to_dict(), "east.yaml")
    out = tmp_path / "east.mcap"
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(path), "--bus", bus,
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    err = _one_line_refusal(proc, time.monotonic() - start)
    assert err.startswith(f"flowform run: error: {path}: flow.free_stream: the streamline from the start passes ")
    assert "sink swallows a stream only" in err and "toward: goal}" in err and "flow.sink.strength" in err
    assert not out.exists()  # refused before any node or process started


def test_world_service_refuses_before_waiting_for_the_others(tmp_path):
    path = _write(tmp_path, goal_due_east(load_scenario(PAPER)).to_dict(), "east.yaml")
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "flowform_services.world", "--scenario", str(path),
                           "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", "east"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    err = _one_line_refusal(proc, time.monotonic() - start)
    assert err.startswith(f"world: {path}: flow.free_stream: ") and "toward: goal}" in err


def test_panels_reports_the_preflight(tmp_path):
    path = _write(tmp_path, goal_due_east(load_scenario(PAPER)).to_dict(), "east.yaml")
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "panels", str(path), "--json"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    report = strict_json(proc.stdout)["preflight"]
    assert report["ok"] is False and report["cause"] == MISSES_GOAL and report["time_needed"] is None
    assert report["message"] == preflight(load_scenario(path)).message
    assert report["closest_approach"] > 20.0 and report["path_length"] > 80.0
    text = subprocess.run([sys.executable, "-m", "flowform_cli.main", "panels", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60).stdout
    assert f"pre-flight: misses_goal: {report['message']}\n" in text
