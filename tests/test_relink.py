"""Re-linking (formation.on_loss: relink): a follower process SIGKILLed mid-run, the world
re-links the cascade around it, the run reaches the goal, and the rest re-forms."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading

import numpy as np
import pytest
from conftest import paper_scenario

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform.scenario import scenario_from_dict
from flowform_cli.cosim import free_port, run_cosim, service_commands
from flowform_cli.replay import check_in_process
from flowform_protocol import topics
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import recording_metrics, true_relative_states


def relinking_scenario(**top: object):
    data = paper_scenario(**top).to_dict()
    data["formation"]["on_loss"] = "relink"
    return scenario_from_dict(data, "relink-test")


def test_on_loss_is_checked():
    data = paper_scenario().to_dict()
    data["formation"]["on_loss"] = "ignore"
    with pytest.raises(ValueError, match=r"formation\.on_loss: expected abort or relink"):
        scenario_from_dict(data, "bad")


def test_the_world_relinks_the_follower_of_a_lost_robot():
    from flowform_protocol.nodes import WorldNode

    scenario = relinking_scenario().with_overrides(followers=4)
    node = WorldNode(scenario, "r")
    node.start_tick()
    node.lose(3, "liveliness lost")
    out = node.finish_tick({i: {"v": 0.5, "omega": 0.0} for i in (1, 2, 4, 5)})
    (event,) = [m for t, m in out if t == topics.EVENTS]
    assert event["kind"] == "relink" and "robot 4 now follows robot 2" in event["message"]
    bearings = {t: m for t, m in node.start_tick() if topics.kind_of(t) == "bearing"}
    assert topics.bearing(3) not in bearings
    assert bearings[topics.bearing(4)]["leader"] == 2 and "leader" not in bearings[topics.bearing(5)]
    # robot 4's measurement is now of robot 2 (4 sigma of the noise), not of robot 3
    poses = node.world.poses
    to_2, to_3 = relative_state(poses[1], poses[3])[1], relative_state(poses[2], poses[3])[1]
    assert abs(wrap(to_2 - to_3)) > 1.0
    assert abs(wrap(bearings[topics.bearing(4)]["phi"] - to_2)) < 0.7


@pytest.mark.parametrize("first", ["supervisor", "gone"])
def test_a_lost_group_is_one_relink_whichever_report_comes_first(first):
    # the launcher (--supervised) and the liveliness token both tell of a dead group process,
    # in either order: its robots are lost together, in one event
    from flowform_protocol.nodes import WorldNode
    from flowform_services.world import WorldService

    service = object.__new__(WorldService)  # the control handler alone, without a bus
    service.node = WorldNode(relinking_scenario().with_overrides(followers=5), "r")
    service.relinks, service.started = True, True
    service.hosts = {"leader": [1], "followers-2-3": [2, 3], "followers-4-5": [4, 5], "follower-6": [6]}
    service.alive = set(service.hosts) | {"logger"}
    service.node.start_tick()
    reports = {"supervisor": ("supervisor", "followers-4-5 killed by SIGKILL"), "gone": ("gone", "followers-4-5")}
    second = "gone" if first == "supervisor" else "supervisor"
    for kind in (first, second):
        service._handle_control(reports[kind], tick=1)
    assert "followers-4-5" not in service.needed()
    out = service.node.finish_tick({i: {"v": 0.5, "omega": 0.0} for i in (1, 2, 3, 6)})
    (event,) = [m for t, m in out if t == topics.EVENTS and m["kind"] == "relink"]
    assert event["message"].startswith("robots 4, 5 lost") and event["message"].endswith("robot 6 now follows robot 3")


def _kill_mid_run(tmp_path, scenario, name: str, index: str, groups: int | None = None):
    """A bus run of ``scenario`` whose follower process ``name`` (``--index index``) is
    SIGKILLed at t = 20 s; the run must still end ok.  Returns its recording."""
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(scenario.to_dict()))
    run_id = f"{name}-{os.getpid()}"
    out = tmp_path / f"{name}.mcap"
    cmds = service_commands(path, scenario, out, run_id, f"tcp/127.0.0.1:{free_port()}", None, None, False, 5.0,
                            groups=groups)
    assert name in cmds
    reached = threading.Event()
    holder: dict = {}

    def progress(tick: int, _wall: float) -> None:
        if tick >= 2000:
            reached.set()

    followers = frozenset(n for n in cmds if n.startswith("follower"))
    thread = threading.Thread(target=lambda: holder.update(r=run_cosim(cmds, progress=progress, expendable=followers)))
    thread.start()
    assert reached.wait(300), "the run did not get to t = 20 s"
    found = subprocess.run(["pgrep", "-f", f"flowform_services.follower --index {index} .*--run-id {run_id}"],
                           capture_output=True, text=True).stdout.split()
    assert found, f"no {name} process"
    os.kill(int(found[0]), signal.SIGKILL)
    thread.join(timeout=900)
    assert not thread.is_alive()
    result = holder["r"]
    assert result.ok, result.errors
    return read_recording(out)


@pytest.mark.slow
def test_sigkill_of_the_middle_follower_relinks_and_the_cascade_reforms(tmp_path):
    rec = _kill_mid_run(tmp_path, relinking_scenario().with_overrides(followers=4), "follower-3", "3")  # 5 robots
    relinks = [e for e in rec.messages[topics.EVENTS] if e["kind"] == "relink"]
    assert len(relinks) == 1 and "robot 3 lost" in relinks[0]["message"]
    assert "robot 4 now follows robot 2" in relinks[0]["message"]
    metrics = recording_metrics(rec.scenario, rec.messages)
    assert metrics["goal_reached"]
    (relink,) = metrics["followers"]["4"]["relinks"]
    # R4 is 1.8 m from R2 when R3 is lost: it takes time to close up (not counted from R3's distance)
    assert relink["recovery_time"] is not None and 2.0 < relink["recovery_time"] < 60.0
    # the rest of the cascade holds its distances at the end: R4 to R2, R5 to R4
    for i in (4, 5):
        assert abs(true_relative_states(rec.messages, i)[-1, 0] - 0.9) < 0.1
    assert metrics["min_robot_separation"] > 0.05  # R4 went round R3, which stands where it stopped
    print(f"re-link at t = {relink['t']:.2f} s, R4 within 0.1 m after {relink['recovery_time']:.2f} s, "
          f"min separation {metrics['min_robot_separation']:.3f} m")
    difference, _ = check_in_process(rec)  # the run replays, the re-link included
    assert difference is None, difference


@pytest.mark.slow
def test_sigkill_of_a_follower_group_relinks_past_all_its_members(tmp_path):
    # 6 robots: groups 2-3, 4-5, 6
    rec = _kill_mid_run(tmp_path, relinking_scenario().with_overrides(followers=5), "followers-4-5", "4-5", groups=3)
    (relink,) = [e for e in rec.messages[topics.EVENTS] if e["kind"] == "relink"]
    assert relink["message"].startswith("robots 4, 5 lost (liveliness lost)"), relink["message"]
    assert relink["message"].endswith(": robot 6 now follows robot 3"), relink["message"]
    lost_at = relink["tick"]
    assert all(rec.messages[topics.cmd(i)][-1]["tick"] <= lost_at for i in (4, 5))  # no command after
    assert rec.messages[topics.bearing(6)][-1]["leader"] == 3
    metrics = recording_metrics(rec.scenario, rec.messages)
    assert metrics["goal_reached"]
    assert list(metrics["followers"]["4"]["relinks"]) == [] and list(metrics["followers"]["5"]["relinks"]) == []
    (recovery,) = metrics["followers"]["6"]["relinks"]
    assert recovery["recovery_time"] is not None and 2.0 < recovery["recovery_time"] < 60.0
    assert abs(true_relative_states(rec.messages, 6)[-1, 0] - 0.9) < 0.1  # R6 holds its distance to R3
    # R6 went round the lost robots, which stand where they stopped (an obstacle to its sensor)
    assert metrics["min_robot_separation"] > 0.05
    print(f"group re-link at t = {recovery['t']:.2f} s, R6 within 0.1 m after {recovery['recovery_time']:.2f} s, "
          f"min separation {metrics['min_robot_separation']:.3f} m")
    difference, _ = check_in_process(rec)  # the run replays, the lost block included
    assert difference is None, difference


def test_recovery_counts_from_the_first_measurement_of_the_new_leader():
    from flowform.metrics import RunRecord, recovery_times

    # R3 lost in tick 9: R4 still measured R3 (at rho_d) then; from tick 10 it measures R2, 1.8 m
    # away, and closes up by 0.15 m per tick
    rho = np.concatenate([np.full(10, 0.9), np.maximum(0.9, 1.8 - 0.15 * np.arange(20))])
    truth = {4: np.column_stack([rho, np.zeros_like(rho), np.zeros_like(rho)])}
    desired = {4: np.column_stack([np.full(len(rho), 0.9), np.zeros(len(rho))])}
    run = RunRecord(None, len(rho), [], {}, {}, None,
                    relinks=[(9, "robot 3 lost (x) at tick 9: robot 4 now follows robot 2")])
    (entry,) = recovery_times(run, truth, desired, 0.5)[4]
    # within 0.1 m once 1.8 - 0.15 j < 1.0, j = 6: tick 16, 7 ticks after the loss
    assert entry == {"t": 4.5, "recovery_time": 3.5}
