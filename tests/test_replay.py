"""Replay: golden recordings re-run bit for bit; a tampered recording is caught and named."""

from __future__ import annotations

import filecmp
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest
from conftest import ROOT

from flowform.scenario import scenario_from_dict
from flowform_cli.replay import check_in_process, check_service
from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.recording import RecordingWriter, read_recording

GOLDEN = sorted((ROOT / "recordings").glob("*.mcap"))


def rewrite(src: Path, dst: Path, tamper=None, scenario=None) -> None:
    """Copy a recording message by message, letting ``tamper(topic, payload)`` edit payloads
    (or drop one: None); ``scenario``: embed this one instead."""
    rec = read_recording(src)
    ticks: dict[int, list] = defaultdict(list)
    for topic, msgs in rec.messages.items():
        for payload in msgs:
            if tamper is not None:
                payload = tamper(topic, dict(payload))
                if payload is None:  # dropped
                    continue
            ticks[payload["tick"]].append((topic, payload))
    writer = RecordingWriter(dst, rec.scenario if scenario is None else scenario, rec.run_id,
                             environment=rec.environment)
    for tick in sorted(ticks):
        writer.write_tick(tick, ticks[tick])
    writer.close()


def test_there_are_golden_recordings():
    assert {p.name for p in GOLDEN} >= {"paper-5s.mcap", "cascade10-2s.mcap", "walls-5s.mcap"}
    assert sum(p.stat().st_size for p in GOLDEN) < 5_000_000


@pytest.mark.parametrize("golden", GOLDEN, ids=lambda p: p.name)
def test_golden_replays_bit_for_bit(golden):
    rec = read_recording(golden)
    assert not rec.truncated
    diff, compared = check_in_process(rec)
    assert diff is None, str(diff)
    assert compared >= rec.ticks * (4 * rec.n_robots - 3)


@pytest.mark.parametrize("golden", GOLDEN, ids=lambda p: p.name)
def test_golden_is_what_the_code_records_today(golden, tmp_path):
    """If this fails after an intended change, run recordings/regenerate.sh."""
    rec = read_recording(golden)
    again = tmp_path / golden.name
    run_in_process(scenario_from_dict(rec.scenario, "golden"), again, rec.run_id)
    fresh = read_recording(again)
    # every message, bit for bit (repr keeps a float's bits and a signed zero)
    assert json.dumps(fresh.messages, sort_keys=True) == json.dumps(rec.messages, sort_keys=True)
    if fresh.environment == rec.environment:  # and the file itself, where the versions are the golden's
        assert filecmp.cmp(golden, again, shallow=False)


def test_copying_a_recording_is_exact(tmp_path):
    copy = tmp_path / "copy.mcap"
    rewrite(GOLDEN[0], copy)
    assert filecmp.cmp(GOLDEN[0], copy, shallow=False)


def test_an_altered_command_is_caught_and_named(tmp_path):
    golden = ROOT / "recordings" / "paper-5s.mcap"
    bad = tmp_path / "tampered.mcap"

    def tamper(topic, payload):
        if topic == topics.cmd(2) and payload["tick"] == 123:
            payload["v"] = float.fromhex(payload["v"].hex()) * (1 + 2 ** -52)  # one ulp
        return payload

    rewrite(golden, bad, tamper)
    diff, _ = check_in_process(read_recording(bad))
    assert diff is not None and diff.tick == 123 and diff.topic == topics.cmd(2)
    assert "field 'v'" in diff.detail
    out = subprocess.run([sys.executable, "-m", "flowform_cli.main", "replay", str(bad), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "tick 123" in out.stderr and "/robot/2/cmd" in out.stderr


def test_truncated_recording_replays_the_ticks_it_holds(tmp_path):
    golden = ROOT / "recordings" / "paper-5s.mcap"
    cut = tmp_path / "cut.mcap"
    data = golden.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    assert rec.truncated and 0 < rec.ticks < 500
    diff, _ = check_in_process(rec)
    assert diff is None, str(diff)


@pytest.mark.slow
@pytest.mark.parametrize(("service", "index"), [("follower", 3), ("leader", None)])
def test_replay_to_the_real_service_over_zenoh(service, index):
    rec = read_recording(ROOT / "recordings" / "paper-5s.mcap")
    diff, compared = check_service(rec, service, index)
    assert diff is None, str(diff)
    assert compared == (2 * rec.ticks if service == "follower" else rec.ticks + 1)  # + the plan at tick 0


@pytest.mark.slow
def test_replay_to_the_real_service_catches_an_altered_input(tmp_path):
    golden = ROOT / "recordings" / "paper-5s.mcap"
    bad = tmp_path / "tampered.mcap"

    def tamper(topic, payload):
        if topic == topics.bearing(3) and payload["tick"] == 200:
            payload["phi"] += 1e-3
        return payload

    rewrite(golden, bad, tamper)
    diff, _ = check_service(read_recording(bad), "follower", 3)
    assert diff is not None and diff.tick == 200 and diff.topic in (topics.cmd(3), topics.estimate(3))


def test_a_recording_from_before_the_implementation_key_replays_with_filterpy():
    """Recordings made before estimator.implementation existed ran filterpy's UKF."""
    from flowform_cli.replay import recorded_scenario

    rec = read_recording(GOLDEN[0])
    data = rec.scenario
    assert data["estimator"]["implementation"] == "batched"
    del data["estimator"]["implementation"]
    assert recorded_scenario(rec)["estimator"]["implementation"] == "filterpy"
    data["estimator"]["implementation"] = "batched"
    assert recorded_scenario(rec)["estimator"]["implementation"] == "batched"


def test_a_filterpy_recording_replays_with_filterpy(tmp_path):
    """A run made with filterpy's UKF replays clean (its filters tick by tick), and the same
    inputs replayed with the batched filter differ at the first tick a filter steps: the replay
    runs the recorded implementation, not merely the default."""
    rec = read_recording(GOLDEN[0])
    data = rec.scenario
    data["estimator"]["implementation"] = "filterpy"
    path = tmp_path / "filterpy.mcap"
    run_in_process(scenario_from_dict(data, "filterpy"), path, rec.run_id)
    diff, compared = check_in_process(read_recording(path))
    assert diff is None and compared > 0
    relabelled = tmp_path / "relabelled.mcap"
    rewrite(path, relabelled, scenario={**data, "estimator": {**data["estimator"], "implementation": "batched"}})
    relabelled_rec = read_recording(relabelled)
    diff, _ = check_in_process(relabelled_rec)
    followers = range(2, relabelled_rec.n_robots + 1)
    assert diff is not None and diff.tick == 1  # an estimate, or a command made from one
    assert diff.topic in {t for i in followers for t in (topics.estimate(i), topics.cmd(i))}, diff


def _ulp(value: float) -> float:
    return float.fromhex(value.hex()) * (1 + 2 ** -52)


@pytest.mark.parametrize(("robot", "tick", "field"), [(3, 123, "covariance"), (2, 321, "phi"), (3, 1, "rho")])
def test_a_filter_state_altered_by_one_ulp_is_caught_at_its_tick(tmp_path, robot, tick, field):
    """A recorded filter state one ulp off is the first difference, at that tick, on that
    follower's estimate, naming the field."""
    golden = ROOT / "recordings" / "paper-5s.mcap"
    bad = tmp_path / "tampered.mcap"

    def tamper(topic, payload):
        if topic == topics.estimate(robot) and payload["tick"] == tick:
            if field == "covariance":
                payload["covariance"] = [*payload["covariance"][:4], _ulp(payload["covariance"][4]),
                                         *payload["covariance"][5:]]
            else:
                payload[field] = _ulp(payload[field])
        return payload

    rewrite(golden, bad, tamper)
    diff, _ = check_in_process(read_recording(bad))
    assert diff is not None and diff.tick == tick
    assert diff.topic == topics.estimate(robot) and f"field '{field}'" in diff.detail


@pytest.mark.parametrize("change", ["negated", "zero", "dropped"])
def test_a_recorded_filter_state_the_filter_cannot_step_from_is_named_not_a_crash(tmp_path, change):
    """A covariance that is not positive definite (or an estimate missing) at tick 100: the
    difference is at tick 100, on that estimate, and the command line says so in one line."""
    golden = ROOT / "recordings" / "paper-5s.mcap"
    bad = tmp_path / "tampered.mcap"

    def tamper(topic, payload):
        if topic == topics.estimate(3) and payload["tick"] == 100:
            if change == "dropped":
                return None
            payload["covariance"] = ([-payload["covariance"][0], *payload["covariance"][1:]] if change == "negated"
                                     else [0.0] * 9)
        return payload

    rewrite(golden, bad, tamper)
    found, _ = check_in_process(read_recording(bad))
    assert found is not None and (found.tick, found.topic) == (100, topics.estimate(3))
    out = subprocess.run([sys.executable, "-m", "flowform_cli.main", "replay", str(bad), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "internal" not in out.stderr and "Traceback" not in out.stderr
    assert out.stderr.strip().count("\n") == 0 and "tick 100" in out.stderr


def test_an_altered_bearing_is_caught_at_its_tick(tmp_path):
    golden = ROOT / "recordings" / "cascade10-2s.mcap"
    bad = tmp_path / "tampered.mcap"

    def tamper(topic, payload):
        if topic == topics.bearing(7) and payload["tick"] == 150:
            payload["phi"] = _ulp(payload["phi"])
        return payload

    rewrite(golden, bad, tamper)
    found, _ = check_in_process(read_recording(bad))
    assert found is not None and found.tick == 150 and found.topic == topics.bearing(7), found


def test_a_join_event_in_a_run_without_late_joiners_is_a_difference_not_a_crash(tmp_path):
    """A recorded join of a follower that was never waiting: the replay names it."""
    bad = tmp_path / "join.mcap"

    def tamper(topic, payload):
        if topic == topics.EVENTS and payload["tick"] == 0 and payload["kind"] == "start":
            return {**payload, "kind": "join", "follower": 2, "leader": 1}
        return payload

    rewrite(ROOT / "recordings" / "paper-5s.mcap", bad, tamper)
    diff, _ = check_in_process(read_recording(bad))
    assert diff is not None and (diff.tick, diff.topic) == (0, topics.EVENTS)
