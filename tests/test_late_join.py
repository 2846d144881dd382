"""Late joiners (formation.late_join): a follower that turns up after tick 0 enters the run
behind the tail of the cascade, its join is recorded and replayed; a claim with no free slot
is refused in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest
from conftest import paper_scenario

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform.scenario import ScenarioError, scenario_from_dict
from flowform_cli.cosim import free_port, run_cosim, service_commands
from flowform_cli.replay import check_in_process
from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.nodes import WorldNode
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import recording_metrics


def late_scenario(late: int = 1, followers: int = 3, **formation: object):
    data = paper_scenario().with_overrides(followers=followers, late_join=late).to_dict()
    data["formation"].update(formation)
    return scenario_from_dict(data, "late-test")


def joins(messages: dict) -> list[dict]:
    return [e for e in messages[topics.EVENTS] if e["kind"] == "join"]


def test_late_join_is_checked_and_kept_only_when_used():
    with pytest.raises(ScenarioError, match=r"formation\.late_join: 3 late-join slots, but only 2 followers"):
        paper_scenario().with_overrides(late_join=3)
    with pytest.raises(ScenarioError, match=r"formation\.late_join: .*>= 0"):
        paper_scenario().with_overrides(late_join=-1)
    assert "late_join" not in paper_scenario().with_overrides(late_join=0).formation
    assert late_scenario().formation["late_join"] == 1


def test_a_joiner_enters_behind_the_tail_at_a_tick_boundary():
    node = WorldNode(late_scenario(late=2, followers=4), "j")  # robots 4 and 5 may join late
    assert node.waiting == {4, 5} and node.active == [1, 2, 3]
    for _ in range(300):
        out = node.start_tick()
        assert topics.bearing(4) not in dict(out)
        node.finish_tick({i: {"v": 0.8, "omega": 0.1} for i in (1, 2, 3)})
    node.lose(3, "liveliness lost")  # the tail is lost before anyone joins
    node.finish_tick({i: {"v": 0.8, "omega": 0.1} for i in (1, 2)})
    node.join(5)  # robot 5 waits for robot 4, the slot before it
    out = dict(node.start_tick())
    assert topics.bearing(5) not in out and node.waiting == {4, 5}
    node.finish_tick({1: {"v": 0.8, "omega": 0.1}, 2: {"v": 0.8, "omega": 0.1}})
    tail = node.world.poses[1].copy()
    node.join(4)
    k = node.tick
    out = node.start_tick()
    events = joins({topics.EVENTS: [m for t, m in out if t == topics.EVENTS]})
    assert [(e["tick"], e["follower"], e["leader"]) for e in events] == [(k, 4, 2), (k, 5, 4)]
    messages = dict(out)
    # robot 4 follows robot 2 (its bearing says so), robot 5 follows robot 4
    assert messages[topics.bearing(4)]["leader"] == 2 and "leader" not in messages[topics.bearing(5)]
    # robot 4 entered at its slot behind robot 2, at twice the desired distance, with its heading
    pose4 = node.world.poses[3]
    rho, phi, alpha = relative_state(tail, pose4)
    spec = node.world.scenario.followers[2]
    assert abs(rho - 2 * spec.distance) < 1e-9 and abs(wrap(phi - spec.bearing)) < 1e-9 and abs(alpha) < 1e-12
    assert node.active == [1, 2, 4, 5]


def test_a_spawn_that_is_not_clear_waits():
    node = WorldNode(late_scenario(), "j")
    for _ in range(10):
        node.start_tick()
        node.finish_tick({i: {"v": 0.5, "omega": 0.0} for i in (1, 2, 3)})
    spawn = node.world.spawn_pose(4)
    node.world.poses[1, :2] = spawn[:2] + [0.3, 0.0]  # robot 2 stands where robot 4 would enter
    assert "from another robot" in node.world.spawn_blocked(4, spawn)
    node.join(4)
    assert not joins({topics.EVENTS: [m for t, m in node.start_tick() if t == topics.EVENTS]})
    assert node.waiting == {4}
    node.finish_tick({i: {"v": 0.5, "omega": 0.0} for i in (1, 2, 3)})
    node.world.poses[1, :2] = spawn[:2] + [5.0, 0.0]
    assert [e["follower"] for e in joins({topics.EVENTS: [m for t, m in node.start_tick()
                                                           if t == topics.EVENTS]})] == [4]


def test_an_in_process_late_join_converges_and_replays(tmp_path):
    scenario = late_scenario().with_overrides(duration=60.0)
    out = tmp_path / "late.mcap"
    run_in_process(scenario, out, "late", joins={4: 1500})
    rec = read_recording(out)
    (event,) = joins(rec.messages)
    assert (event["tick"], event["follower"], event["leader"]) == (1500, 4, 3)
    assert rec.messages[topics.bearing(4)][0]["tick"] == 1500
    m = recording_metrics(rec.scenario, rec.messages)
    join = m["followers"]["4"]["join"]
    assert join["t"] == 15.0 and join["recovery_time"] is not None and join["recovery_time"] < 40.0
    assert m["followers"]["4"]["max_distance_estimation_error"] < 0.2  # its filter, from its join on
    assert m["min_robot_separation"] > 0.2
    difference, _ = check_in_process(rec)
    assert difference is None, difference


def test_a_run_whose_followers_all_join_late_runs_and_replays(tmp_path):
    """Until the first joiner turns up the follower group has nobody to step: nothing is
    sent for them, and the run goes on (it used to stop on "input frames of different ticks")."""
    scenario = late_scenario(late=2, followers=2).with_overrides(duration=3.0)
    out = tmp_path / "all-late.mcap"
    run_in_process(scenario, out, "all-late", joins={2: 10, 3: 20})
    rec = read_recording(out)
    assert [(e["tick"], e["follower"]) for e in joins(rec.messages)] == [(10, 2), (20, 3)]
    assert rec.messages[topics.estimate(2)][0]["tick"] == 10 and rec.messages[topics.estimate(3)][0]["tick"] == 20
    difference, _ = check_in_process(rec)
    assert difference is None, difference


def _follower(endpoint: str, run_id: str) -> list[str]:
    return [sys.executable, "-m", "flowform_services.follower", "--connect", endpoint, "--run-id", run_id,
            "--tick-timeout", "5.0"]


@pytest.mark.slow
def test_a_follower_process_started_late_joins_the_run(tmp_path):
    scenario = late_scenario()  # 4 robots; robot 4 may join late
    path = tmp_path / "late.json"
    path.write_text(json.dumps(scenario.to_dict()))
    run_id = f"late-{os.getpid()}"
    out = tmp_path / "late.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # paced at one tick per tc, so that the late process (started at t >= 3 s) joins early in the run
    cmds = service_commands(path, scenario, out, run_id, endpoint, None, None, True, 5.0)
    del cmds[topics.service_name(4)]  # the run starts without robot 4
    started, later = threading.Event(), threading.Event()

    def progress(tick: int, _wall: float) -> None:
        if tick >= 300:
            started.set()
        if tick >= 4000:
            later.set()

    holder: dict = {}
    thread = threading.Thread(target=lambda: holder.update(r=run_cosim(cmds, progress=progress)))
    thread.start()
    joiner = extra = None
    try:
        assert started.wait(300), "the run did not get to t = 3 s"
        joiner = subprocess.Popen(_follower(endpoint, run_id), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True)
        assert later.wait(300), "the run did not get to t = 40 s"
        # a second late follower finds the one slot taken: refused in one line
        extra = subprocess.run(_follower(endpoint, run_id), capture_output=True, text=True, timeout=60)
        thread.join(timeout=900)
        assert not thread.is_alive()
        assert joiner.wait(timeout=30) == 0, joiner.stderr.read()
    finally:
        for proc in (joiner,):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert extra.returncode == 1
    lines = extra.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused the claim" in lines[0] and "no free late-join slot" in lines[0], lines
    result = holder["r"]
    assert result.ok, result.errors
    rec = read_recording(out)
    (event,) = joins(rec.messages)
    assert event["follower"] == 4 and event["leader"] == 3 and event["tick"] >= 300
    m = recording_metrics(rec.scenario, rec.messages)
    assert m["goal_reached"]
    join = m["followers"]["4"]["join"]
    assert join["recovery_time"] is not None and join["recovery_time"] < 40.0
    assert m["min_robot_separation"] > 0.2
    print(f"late join at t = {join['t']:.2f} s, within 0.1 m after {join['recovery_time']:.2f} s, "
          f"min separation {m['min_robot_separation']:.3f} m")
    difference, _ = check_in_process(rec)  # the join replays bit for bit
    assert difference is None, difference


def test_a_joiner_takes_the_formation_changes_made_while_it_waited(tmp_path):
    """A schedule entry for R4 at t = 5 s, before R4 joins at t = 15 s: the world repeats R4's
    setpoint in the /formation message of its join tick, and R4 ends on that setpoint, not on
    the scenario's; replay gives the same bytes' worth of messages."""
    change = {"robot": 4, "distance": 1.4, "bearing": "3pi/2"}
    scenario = late_scenario(schedule=[{"t": 5.0, "followers": [change]}]).with_overrides(duration=60.0)
    out = tmp_path / "late.mcap"
    run_in_process(scenario, out, "late", joins={4: 1500})
    rec = read_recording(out)
    formations = rec.messages[topics.FORMATION]
    assert [m["tick"] for m in formations] == [500, 1500]
    (again,) = formations[1]["followers"]
    assert again == formations[0]["followers"][0] and again["robot"] == 4 and again["distance"] == 1.4
    pose = {i: rec.messages[topics.pose(i)][-1] for i in (3, 4)}
    rho, phi, _ = relative_state(*[(pose[i]["x"], pose[i]["y"], pose[i]["theta"]) for i in (3, 4)])
    assert abs(rho - 1.4) < 0.1 and abs(wrap(phi - again["bearing"])) < 0.15
    difference, _ = check_in_process(rec)
    assert difference is None, difference
