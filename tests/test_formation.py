"""Formation transformations: schedule entries and live commands, applied at a tick boundary,
recorded on /formation, the same either way; the checks on setpoints."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
import threading

import numpy as np
import pytest
from conftest import paper_scenario

from flowform.scenario import ScenarioError, parse_setpoints, scenario_from_dict
from flowform_cli.cosim import free_port, run_cosim, service_commands
from flowform_cli.replay import check_in_process
from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import recording_metrics, true_relative_states


def with_schedule(schedule: list, **top: object):
    data = paper_scenario(**top).to_dict()
    data["formation"]["schedule"] = schedule
    return scenario_from_dict(data, "schedule-test")


def test_a_schedule_entry_applies_at_the_first_tick_at_or_after_its_time(tmp_path):
    scenario = with_schedule([{"t": 1.005, "followers": [{"robot": 3, "distance": 1.4, "bearing": "3pi/2"}]}],
                             duration=2.0)
    out = tmp_path / "s.mcap"
    run_in_process(scenario, out)
    rec = read_recording(out)
    (change,) = rec.messages[topics.FORMATION]
    assert change["tick"] == 101 and change["t"] == pytest.approx(1.01)
    assert change["followers"] == [{"robot": 3, "distance": 1.4, "bearing": pytest.approx(-np.pi / 2)}]
    assert change["transition"] == 10.0
    difference, _ = check_in_process(rec)
    assert difference is None  # the follower replays it from its input frames


def test_a_transformation_reaches_its_new_setpoint_smoothly(tmp_path):
    """R3 moves from 0.9 m to 1.6 m behind R2 from t = 40 s; by 40 + T + 25 s it holds the new
    distance; the report measures against the reference, and no two robots touch."""
    scenario = with_schedule([{"t": 40.0, "followers": [{"robot": 3, "distance": 1.6, "bearing": "3pi/2"}]}],
                             duration=75.0)
    out = tmp_path / "t.mcap"
    run_in_process(scenario, out)
    rec = read_recording(out)
    truth = true_relative_states(rec.messages, 3)
    assert abs(truth[3999, 0] - 0.9) < 0.15  # before: the old slot
    assert abs(truth[-1, 0] - 1.6) < 0.1     # after: the new one
    metrics = recording_metrics(rec.scenario, rec.messages)
    assert metrics["formation_changes"] == [{"t": 40.0, "robots": [3]}]
    assert metrics["min_robot_separation"] > 0.0
    assert metrics["followers"]["3"]["rms_distance_error"] < 0.15  # against the moving reference
    v = np.array([m["v"] for m in rec.messages[topics.cmd(3)]])
    assert np.max(np.abs(np.diff(v))) <= 2.0 * scenario.tc + 1e-12  # slew-limited


@pytest.mark.parametrize(("text", "message"), [
    ("3:0.9", "expected ROBOT:DISTANCE,BEARING"),
    ("7:0.9,3pi/2", "no follower 7 (followers are 2..3)"),
    ("3:-1,3pi/2", "distance must be > 0"),
    ("3:0.9,north", "cannot read bearing 'north'"),
    ("3:0.9,0", "puts the leader abeam"),
    ("3:0.9,pi/2", "would cross the abeam bearings"),
])
def test_bad_setpoints_are_one_line_errors(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_setpoints(text, paper_scenario().formation)


def test_setpoints_parse_radians_and_multiples_of_pi():
    changes = parse_setpoints("3:0.9,3pi/2; 2:1.2,-0.7", paper_scenario().formation)
    assert changes == [{"robot": 3, "distance": 0.9, "bearing": pytest.approx(-np.pi / 2)},
                       {"robot": 2, "distance": 1.2, "bearing": pytest.approx(-0.7)}]


@pytest.mark.parametrize(("entry", "message"), [
    ({"t": 1.0}, "schedule\\[0\\].followers: missing required key"),
    ({"t": 1.0, "followers": [{"robot": 9, "distance": 1.0, "bearing": -1.0}]}, "no follower 9"),
    ({"t": 1.0, "followers": [{"robot": 2, "distance": 1.0, "bearing": 1.0}]}, "would cross the abeam"),
    ({"t": 1.0, "followers": [{"robot": 2, "distance": 1.0, "bearing": -1.0, "speed": 2}]}, "unknown key"),
])
def test_bad_schedule_entries_name_the_key(entry, message):
    data = paper_scenario().to_dict()
    data["formation"]["schedule"] = [entry]
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data, "bad")


@pytest.mark.slow
def test_a_live_command_over_the_bus_records_the_same_run_as_the_schedule(tmp_path):
    """Real processes, paced in real time; `flowform formation` sends the command mid-run.
    The world applies it at a tick boundary k; the same change written as a schedule entry at
    t = k tc gives the same messages on every topic, tick by tick."""
    base = paper_scenario(duration=40.0)  # paced: 40 s of wall time, for the commands to arrive
    scenario_path = tmp_path / "live.json"
    scenario_path.write_text(json.dumps(base.to_dict()))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus_out = tmp_path / "bus.mcap"
    cmds = service_commands(scenario_path, base, bus_out, "live-test", endpoint, None, None, True, 10.0)
    started = threading.Event()
    result: dict = {}

    def progress(tick: int, _wall: float) -> None:
        if tick >= 100:
            started.set()

    runner = threading.Thread(target=lambda: result.setdefault("cosim", run_cosim(cmds, progress=progress)))
    runner.start()
    assert started.wait(60.0), "the run did not start"
    def formation(*setpoints: str) -> subprocess.CompletedProcess:
        args = [a for sp in setpoints for a in ("--set", sp)]
        return subprocess.run([sys.executable, "-m", "flowform_cli.main", "formation", "--run-id", "live-test",
                               "--connect", endpoint, "--timeout", "30", *args],
                              capture_output=True, text=True, timeout=90)

    bad = formation("3:1.3,pi/2")  # refused by the world, recorded nowhere
    assert bad.returncode == 2 and "would cross the abeam" in bad.stdout, bad.stdout + bad.stderr
    answer = formation("3:1.3,3pi/2", "2:1.1,7pi/4")
    assert answer.returncode == 0, answer.stdout + answer.stderr
    assert "R3: rho_d 1.3 m" in answer.stdout
    runner.join(180.0)
    assert result["cosim"].ok, result["cosim"].errors
    live = read_recording(bus_out)
    (change,) = live.messages[topics.FORMATION]
    k = change["tick"]
    assert 100 <= k < 4000
    data = copy.deepcopy(base.to_dict())
    data["formation"]["schedule"] = [{"t": k * base.tc, "followers": change["followers"]}]
    local_out = tmp_path / "local.mcap"
    run_in_process(scenario_from_dict(data, "scheduled"), local_out, "live-test")
    scheduled = read_recording(local_out)
    assert set(live.messages) == set(scheduled.messages)
    for topic in live.messages:
        assert live.messages[topic] == scheduled.messages[topic], topic
    # the change shows in R3's true distance: it ends at the new rho_d (1.3 m), not the old 0.9 m
    # (where R3 stands at tick k depends on when the command arrived: it may still be closing in)
    truth = true_relative_states(live.messages, 3)
    assert abs(truth[-1, 0] - 1.3) < 0.15 < abs(truth[-1, 0] - 0.9)
