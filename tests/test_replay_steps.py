"""Replay by steps (flowform_cli/replay_steps.py) against the tick-by-tick replay: the same
verdict and count on the recordings it covers, a mismatch wherever the tick-by-tick replay
finds a difference, and the tick-by-tick replay for the recordings it does not cover."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT
from test_replay import GOLDEN, rewrite
from test_tables_path import walled_scenario

from flowform.scenario import load_scenario, scenario_from_dict
from flowform.world import NOISE_BLOCK, World
from flowform_cli.replay import check_file, check_in_process, recorded_scenario
from flowform_cli.replay_steps import check_steps
from flowform_cli.runner import run_in_process
from flowform_protocol import codec, columns, packed, topics
from flowform_protocol.recording import RecordingWriter, read_raw, read_recording

PAPER5 = ROOT / "recordings" / "paper-5s.mcap"


def _steps(path):
    raw = read_raw(path)
    return check_steps(raw, scenario_from_dict(recorded_scenario(raw), "test"))


@pytest.mark.parametrize("golden", GOLDEN, ids=lambda p: p.name)
def test_the_golden_recordings_check_by_steps_with_the_tick_by_tick_count(golden):
    steps = _steps(golden)
    assert steps.matched is True, steps.why
    assert steps.compared == check_in_process(read_recording(golden))[1]


@pytest.mark.parametrize(("path", "layout"), [(ROOT / "recordings" / "cascade10-2s.mcap", packed),
                                               (ROOT / "recordings" / "legacy" / "paper-5s-v0.2.0.mcap", columns)])
def test_the_stacked_decoding_is_decode_table_tick_by_tick(path, layout):
    raw = read_raw(path)
    for topic, kind in topics.COLUMNS.items():
        if topic not in raw.raw:
            continue
        stack = raw.stack(topic)
        for k, data in enumerate(raw.raw[topic]):
            table = layout.decode_table(data, kind, range(1, raw.n_robots + 1))
            assert table.robots == stack.robots and stack.first_lines[k] == codec.encode(table.common)
            for name, values in table.fields:
                if isinstance(values, dict):
                    assert stack.constants[k].get(name, {}) == values
                else:
                    np.testing.assert_array_equal(stack.fields[name][k], values)


def test_noise_drawn_ahead_is_the_noise_of_the_ticks():
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml").with_overrides(followers=3)
    ahead, stepped = World(scenario), World(scenario)
    noise = ahead.noise_ahead(2 * NOISE_BLOCK + 7)
    rows = np.array([stepped._draw_noise(np.arange(3)) for _ in range(2 * NOISE_BLOCK + 7)])
    np.testing.assert_array_equal(noise, rows.transpose(1, 0, 2))
    np.testing.assert_array_equal(ahead._draw_noise(np.arange(3)), stepped._draw_noise(np.arange(3)))


def test_an_arrival_checks_by_steps(tmp_path):
    """A run that ends at the goal: the leader's status changes at the last tick."""
    data = load_scenario(ROOT / "scenarios" / "paper.yaml").to_dict()
    data["leader"]["start"] = [56.7, 55.0, 0.88]
    data["formation"]["followers"] = data["formation"]["followers"][:1]
    path = tmp_path / "arrive.mcap"
    result = run_in_process(scenario_from_dict(data, "arrive"), path, "arrive")
    rec = read_recording(path)
    assert rec.end_event["kind"] == "arrived", result
    steps = _steps(path)
    assert steps.matched is True, steps.why
    assert steps.compared == check_in_process(rec)[1]


def _ulp(value: float) -> float:
    return float.fromhex(value.hex()) * (1 + 2 ** -52)


def _one(topic_name, tick, change):
    def tamper(topic, payload):
        if topic == topic_name and payload["tick"] == tick:
            return change(payload)
        return payload
    return tamper


def _field(name, fn=_ulp):
    def change(payload):
        payload[name] = fn(payload[name])
        return payload
    return change


def _covariance(payload):
    payload["covariance"] = [*payload["covariance"][:4], _ulp(payload["covariance"][4]), *payload["covariance"][5:]]
    return payload


TAMPERINGS = {
    "clock t": (topics.CLOCK, 40, _field("t")),
    "pose t": (topics.pose(2), 40, _field("t")),
    "start pose": (topics.pose(3), 0, _field("x")),
    "pose x": (topics.pose(1), 77, _field("x")),
    "pose theta, last tick": (topics.pose(3), 500, _field("theta")),
    "bearing phi": (topics.bearing(2), 250, _field("phi")),
    "bearing alpha": (topics.bearing(3), 0, _field("alpha")),
    "leader v": (topics.cmd(1), 300, _field("v")),
    "leader flow speed": (topics.cmd(1), 12, _field("flow_speed")),
    "leader status": (topics.cmd(1), 200, _field("status", lambda _: "stagnation")),
    "follower omega": (topics.cmd(3), 499, _field("omega")),
    "follower v, tick 0": (topics.cmd(2), 0, _field("v", lambda v: v + 0.5)),
    "estimate rho": (topics.estimate(2), 1, _field("rho")),
    "estimate covariance": (topics.estimate(3), 123, _covariance),
    "estimate observability": (topics.estimate(3), 60, _field("observability")),
    "estimate excitation": (topics.estimate(2), 480, _field("excitation", lambda e: e + 1e-3)),
    "covariance not positive definite": (topics.estimate(3), 100, lambda p: {**p, "covariance": [0.0] * 9}),
    "a dropped estimate": (topics.estimate(2), 100, lambda p: None),
    "the run id": (topics.CLOCK, 9, _field("run_id", lambda _: "other")),
    "the plan": (topics.PLAN, 0, _field("condition_number")),
    "an event": (topics.EVENTS, 0, _field("message", lambda m: m + ".")),
    "a safety flag": (topics.cmd(2), 33, lambda p: {**p, "safety": True}),
}


@pytest.mark.parametrize("name", TAMPERINGS)
def test_a_tampered_recording_does_not_match_by_steps_and_gets_the_tick_by_tick_difference(tmp_path, name):
    topic, tick, change = TAMPERINGS[name]
    bad = tmp_path / "tampered.mcap"
    rewrite(PAPER5, bad, _one(topic, tick, change))
    assert read_raw(bad).raw != read_raw(PAPER5).raw
    steps = _steps(bad)
    assert steps.matched is not True
    expected, compared = check_in_process(read_recording(bad))
    assert expected is not None
    assert check_file(bad)[:2] == (expected, compared)


@pytest.mark.parametrize(("scenario", "why"), [("crossing.yaml", "obstacle")])
def test_recordings_it_does_not_cover_are_replayed_tick_by_tick(tmp_path, scenario, why):
    data = load_scenario(ROOT / "scenarios" / scenario).with_overrides(duration=1.0).to_dict()
    path = tmp_path / "run.mcap"
    run_in_process(scenario_from_dict(data, scenario), path, "cover")
    steps = _steps(path)
    assert steps.matched is None and why in steps.why
    assert check_file(path)[:2] == check_in_process(read_recording(path))


def test_a_truncated_or_filterpy_recording_is_not_covered(tmp_path):
    cut = tmp_path / "cut.mcap"
    data = PAPER5.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert _steps(cut).matched is None and "truncated" in _steps(cut).why
    scenario = read_recording(PAPER5).scenario
    scenario["estimator"]["implementation"] = "filterpy"
    path = tmp_path / "filterpy.mcap"
    run_in_process(scenario_from_dict(scenario, "filterpy").with_overrides(duration=0.5), path, "fp")
    assert _steps(path).matched is None and "filterpy" in _steps(path).why
    assert check_file(path)[0] is None


@pytest.fixture(scope="module")
def walled(tmp_path_factory):
    """A run whose follower 2's safety layer overrides its command (range readings, safety
    flags, a safety event)."""
    path = tmp_path_factory.mktemp("walled") / "walled.mcap"
    run_in_process(walled_scenario(), path, "walled")
    return path


def test_range_readings_and_safety_overrides_check_by_steps(walled):
    rec = read_recording(walled)
    assert rec.messages[topics.topic("proximity", 2)]
    assert any(m.get("safety") for m in rec.messages[topics.cmd(2)])
    assert any(e["kind"] == "safety" for e in rec.messages[topics.EVENTS])
    steps = _steps(walled)
    assert steps.matched is True, steps.why
    assert steps.compared == check_in_process(rec)[1]


def _first(path, topic, where=lambda m: True):
    return next(m["tick"] for m in read_recording(path).messages[topic] if where(m))


def _point(payload):
    payload["points"] = [[_ulp(payload["points"][0][0]), payload["points"][0][1]], *payload["points"][1:]]
    return payload


@pytest.mark.parametrize("name", ["a reading's point", "a dropped reading", "a safety flag left out",
                                  "a safety event's text", "a reading twice", "a safety flag added",
                                  "a status on a follower", "a signed zero"])
def test_a_tampered_reading_flag_or_safety_event_gets_the_tick_by_tick_difference(walled, tmp_path, name):
    near, cmd = topics.topic("proximity", 2), topics.cmd(2)
    if name == "a reading's point":
        tamper = _one(near, _first(walled, near) + 3, _point)
    elif name == "a dropped reading":
        tamper = _one(near, _first(walled, near) + 5, lambda p: None)
    elif name == "a safety flag left out":
        tick = _first(walled, cmd, lambda m: m.get("safety"))
        tamper = _one(cmd, tick, lambda p: {k: v for k, v in p.items() if k != "safety"})
    elif name == "a safety flag added":  # on the tick before the first override
        flagged = [m["tick"] for m in read_recording(walled).messages[cmd] if m.get("safety")]
        assert flagged[0] > 0
        tamper = _one(cmd, flagged[0] - 1, lambda p: {**p, "safety": True})
    elif name == "a status on a follower":
        tamper = _one(topics.cmd(3), 60, lambda p: {**p, "status": "running"})
    elif name == "a signed zero":  # equal in value to what the replay makes, not in bits
        tick = _first(walled, topics.cmd(3), lambda m: m["v"] == 0.0)
        tamper = _one(topics.cmd(3), tick, lambda p: {**p, "v": -0.0})
    elif name == "a safety event's text":
        tick = _first(walled, topics.EVENTS, lambda m: m["kind"] == "safety")
        tamper = _one(topics.EVENTS, tick, lambda p: {**p, "message": p["message"] + "!"} if p["kind"] == "safety"
                      else p)
    bad = tmp_path / "tampered.mcap"
    if name == "a reading twice":  # once more, one point off, before the true one
        tick = _first(walled, near) + 3
        rec = read_recording(walled)
        writer = RecordingWriter(bad, rec.scenario, rec.run_id)
        for k in range(rec.ticks):
            messages = [(topic, m) for topic, ms in rec.messages.items() for m in ms if m["tick"] == k]
            if k == tick:
                (reading,) = [m for topic, m in messages if topic == near]
                messages.insert(0, (near, {**reading, "points": [[x + 0.25, y] for x, y in reading["points"]]}))
            writer.write_tick(k, messages)
        writer.close()
    else:
        rewrite(walled, bad, tamper)
    assert _steps(bad).matched is False
    expected, compared = check_in_process(read_recording(bad), strict=True)  # (strict: the signed zero)
    assert expected is not None
    assert check_file(bad)[:2] == (expected, compared)


def test_a_run_past_obstacles_checks_by_steps(tmp_path):
    """The walls scenario until its followers' range sensors see the walls (from about 21 s)."""
    path = tmp_path / "walls.mcap"
    run_in_process(load_scenario(ROOT / "scenarios" / "walls.yaml").with_overrides(duration=23.0), path, "walls")
    rec = read_recording(path)
    assert rec.messages[topics.topic("proximity", 2)]
    steps = _steps(path)
    assert steps.matched is True, steps.why
    assert steps.compared == check_in_process(rec)[1]


def test_formation_changes_check_by_steps(tmp_path):
    """Changes at tick 0 and later: the /formation messages, their events, the new setpoints."""
    data = load_scenario(ROOT / "scenarios" / "paper.yaml").with_overrides(followers=3, duration=1.5).to_dict()
    data["formation"].update(transition_time=0.2, schedule=[
        {"t": 0.0, "followers": [{"robot": 3, "distance": 1.5, "bearing": 4.0}]},
        {"t": 0.5, "followers": [{"robot": 2, "distance": 1.2, "bearing": 4.5}, {"robot": 4, "distance": 2.0,
                                                                                 "bearing": 4.2}]}])
    path = tmp_path / "changes.mcap"
    run_in_process(scenario_from_dict(data, "changes"), path, "changes")
    rec = read_recording(path)
    assert [m["tick"] for m in rec.messages[topics.FORMATION]] == [0, 50]
    steps = _steps(path)
    assert steps.matched is True, steps.why
    assert steps.compared == check_in_process(rec)[1]
    bad = tmp_path / "tampered.mcap"  # the second change one ulp off
    rewrite(path, bad, _one(topics.FORMATION, 50, lambda p: {**p, "followers": [
        {**p["followers"][0], "distance": _ulp(p["followers"][0]["distance"])}, *p["followers"][1:]]}))
    assert _steps(bad).matched is False
    expected = check_in_process(read_recording(bad))
    assert expected[0] is not None and check_file(bad)[:2] == expected


def test_a_run_stopped_before_its_end_is_replayed_tick_by_tick(tmp_path):
    """A whole file without the event that ended the run (a stopped run): not covered by steps
    (its last tick is not the end), and it matches tick by tick."""
    stopped = tmp_path / "stopped.mcap"
    rewrite(PAPER5, stopped, lambda topic, p: p if p["tick"] <= 300 and p.get("kind") != "timeout" else None)
    steps = _steps(stopped)
    assert steps.matched is None and "did not end by its own outcome" in steps.why
    diff, compared, _, how = check_file(stopped)
    assert diff is None and compared == check_in_process(read_recording(stopped))[1] and how.startswith("tick by tick")


def test_the_leaders_law_on_arrays_is_its_law_pose_by_pose():
    """LeaderController.command_arrays (replay) against command (the run), bit for bit, on
    random poses: near the goal (arrived), in a weak flow (stagnation: the threshold raised)
    and elsewhere."""
    from flowform.agents import LeaderAgent
    from flowform.navigation import LeaderCommand

    ctrl = LeaderAgent(load_scenario(ROOT / "scenarios" / "paper.yaml")).controller
    rng = np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(-25, 65, 400), rng.uniform(-15, 65, 400), rng.uniform(-4, 4, 400)])
    poses[:40, :2] = ctrl.goal + rng.uniform(-1.2, 1.2, (40, 2))
    ctrl.stagnation_speed = float(np.median([np.hypot(*ctrl.field.velocity(p[:2])) for p in poses[40:80]]))
    v, omega, status, speed = ctrl.command_arrays(poses)
    for k, pose in enumerate(poses):
        one = ctrl.command(tuple(pose.tolist()))
        assert (one.status, one.v, one.omega, one.flow_speed) == (status[k], v[k], omega[k], speed[k])
        assert np.signbit([one.v, one.omega]).tolist() == np.signbit([v[k], omega[k]]).tolist()
    assert {s.value for s in status} == {"arrived", "stagnation", "running"}
    assert isinstance(one, LeaderCommand)


def test_may_sense_refuses_a_world_whose_obstacles_move():
    world = World(load_scenario(ROOT / "scenarios" / "crossing.yaml"))
    with pytest.raises(ValueError, match="static obstacles"):
        world.may_sense(world.poses[None])


def test_the_command_kernels_state_is_its_parameters_in_order():
    """BatchedFormationControl._kernel_state against command_rows' parameters after its
    outputs, one by one (by the arrays' identity), and control_kernel.LAST at ``last``."""
    import inspect

    from flowform import control_kernel
    from flowform.agents import FollowerAgent
    from flowform.batched_control import BatchedFormationControl

    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml")
    control = BatchedFormationControl([FollowerAgent(scenario, 2), FollowerAgent(scenario, 3)])
    names = list(inspect.signature(control_kernel.command_rows.py_func).parameters)[8:]
    state = control._kernel_state()
    assert len(names) == len(state) and names[control_kernel.LAST] == "last"
    for name, value in zip(names, state, strict=True):
        own = getattr(control, name, None)
        if isinstance(own, np.ndarray):
            assert value is own, name
    assert state[names.index("k1")] == control.gains[0] and state[names.index("min_sine")] == control.limits[2]


@pytest.mark.parametrize(("change", "why"), [("late_join", "late joiners"), ("apf", "panel planner")])
def test_late_joiners_and_the_apf_leader_are_not_covered(tmp_path, change, why):
    data = load_scenario(ROOT / "scenarios" / "paper.yaml").with_overrides(followers=2, duration=0.5).to_dict()
    if change == "late_join":
        data["formation"]["late_join"] = 1
    else:
        data["leader"]["planner"] = "apf"
    path = tmp_path / "run.mcap"
    run_in_process(scenario_from_dict(data, change), path, change)
    steps = _steps(path)
    assert steps.matched is None and why in steps.why
    assert check_file(path)[:2] == check_in_process(read_recording(path))
