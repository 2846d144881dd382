"""The co-simulation over real Zenoh sessions and real processes (loopback only)."""

from __future__ import annotations

import contextlib
import filecmp
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import paper_scenario

from flowform_cli.cosim import free_port, run_cosim, service_commands
from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.recording import read_recording

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def write_scenario(tmp_path: Path, **changes: object) -> Path:
    path = tmp_path / "scenario.json"  # JSON is YAML
    path.write_text(json.dumps(paper_scenario(**changes).to_dict()))
    return path


def cosim(tmp_path: Path, scenario_path: Path, out: Path, run_id: str, followers: int | None = None,
          tick_timeout: float = 10.0):
    from flowform.scenario import load_scenario

    scenario = load_scenario(scenario_path).with_overrides(followers=followers)
    cmds = service_commands(scenario_path, scenario, out, run_id, f"tcp/127.0.0.1:{free_port()}",
                            None, followers, False, tick_timeout)
    return run_cosim(cmds)


def processes_of(run_id: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", "--", f"--run-id {run_id}"], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_bus_recording_equals_in_process_byte_for_byte(tmp_path):
    scenario_path = write_scenario(tmp_path, duration=3.0)
    bus, local = tmp_path / "bus.mcap", tmp_path / "local.mcap"
    result = cosim(tmp_path, scenario_path, bus, "eq-test")
    assert result.ok, result.errors
    run_in_process(paper_scenario(duration=3.0), local, "eq-test")
    assert filecmp.cmp(bus, local, shallow=False)
    assert read_recording(bus).ticks == 301


def test_two_bus_runs_give_identical_recordings_with_more_followers(tmp_path):
    scenario_path = write_scenario(tmp_path, duration=1.5)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for out in (a, b):
        result = cosim(tmp_path, scenario_path, out, "twice", followers=5)
        assert result.ok, result.errors
    assert filecmp.cmp(a, b, shallow=False)
    assert read_recording(a).n_robots == 6


def test_killing_a_follower_ends_the_run_cleanly(tmp_path):
    scenario_path = write_scenario(tmp_path)  # the full run: long enough to kill mid-way
    out = tmp_path / "killed.mcap"
    run_id = f"kill-{os.getpid()}"
    holder = {}
    thread = threading.Thread(target=lambda: holder.update(r=cosim(tmp_path, scenario_path, out, run_id)))
    thread.start()
    victim = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and victim is None:
        time.sleep(0.2)
        if out.exists() and out.stat().st_size > 20_000:  # the run is under way
            found = subprocess.run(["pgrep", "-f", f"flowform_services.follower --index 3 .*--run-id {run_id}"],
                                   capture_output=True, text=True).stdout.split()
            victim = int(found[0]) if found else None
    assert victim is not None, "the run did not start"
    killed_at = time.monotonic()
    os.kill(victim, signal.SIGKILL)
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert time.monotonic() - killed_at < 10.0
    result = holder["r"]
    assert not result.ok
    assert "follower-3" in result.errors[0] and "tick" in result.errors[0]
    assert processes_of(run_id) == []
    rec = read_recording(out)  # readable, with the fault recorded
    faults = [e for e in rec.messages[topics.EVENTS] if e["kind"] == "fault"]
    assert faults and "follower-3" in faults[0]["message"]
    assert rec.ticks > 10


def test_a_stalled_follower_is_reported_by_tick(tmp_path):
    scenario_path = write_scenario(tmp_path)
    out = tmp_path / "stalled.mcap"
    run_id = f"stall-{os.getpid()}"
    holder = {}
    thread = threading.Thread(target=lambda: holder.update(
        r=cosim(tmp_path, scenario_path, out, run_id, tick_timeout=2.0)))
    thread.start()
    victim = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and victim is None:
        time.sleep(0.2)
        if out.exists() and out.stat().st_size > 20_000:
            found = subprocess.run(["pgrep", "-f", f"flowform_services.follower --index 2 .*--run-id {run_id}"],
                                   capture_output=True, text=True).stdout.split()
            victim = int(found[0]) if found else None
    assert victim is not None
    os.kill(victim, signal.SIGSTOP)  # hung, not dead: its link stays up
    try:
        thread.join(timeout=40)
    finally:
        with contextlib.suppress(ProcessLookupError):  # already stopped for good by the launcher
            os.kill(victim, signal.SIGCONT)
    assert not thread.is_alive()
    result = holder["r"]
    assert not result.ok
    assert ("stalled" in result.errors[0] or "stopped (SIGSTOP)" in result.errors[0]), result.errors
    assert "follower-2" in result.errors[0] and " tick " in result.errors[0]
    time.sleep(0.5)
    assert processes_of(run_id) == []
    rec = read_recording(out)
    assert not rec.truncated  # the logger waited for the world's verdict: the fault is recorded
    faults = [e for e in rec.messages[topics.EVENTS] if e["kind"] == "fault"]
    assert faults and "follower-2" in faults[0]["message"], faults


def test_a_service_that_cannot_reach_the_world_says_so(tmp_path):
    port = free_port()
    start = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "flowform_services.leader", "--connect", f"tcp/127.0.0.1:{port}",
                          "--startup-timeout", "1.5"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1
    assert time.monotonic() - start < 15
    lines = out.stderr.strip().splitlines()
    assert lines and "leader: cannot reach the world" in lines[-1] and str(port) in lines[-1]


def test_a_rogue_session_sending_rejectable_frames_on_every_key_changes_nothing(tmp_path):
    """A real foreign session hears every key of a running run and sends garbage, NaN, huge
    numbers, foreign topics and keys, other runs' and stale frames, copies, forged shutdowns
    and confirmations, and garbage answers to the world's queries: every service refuses them
    in one line per key, and the recording is the clean run's, byte for byte."""
    from flowform_cli.fuzz_bus import fuzz_bus_run

    outcome = fuzz_bus_run(7, tmp_path, frames=150, duration=3.0)
    assert outcome.result.ok, outcome.result.errors
    assert not outcome.tracebacks
    assert outcome.same_bytes
    assert sum(outcome.sent.values()) == 150 and len(outcome.keys) >= 10, outcome.keys
    assert {"world", "logger", "leader", "follower-2", "follower-3"} <= set(outcome.rejected), outcome.rejected
    for name, text in outcome.result.stderr.items():
        for line in text.splitlines():
            assert line.startswith(f"{name}:"), line  # one line each, naming the service


def test_a_rogue_session_on_a_grouped_run_changes_nothing(tmp_path):
    """The same rogue on a run whose followers are in two groups: it also sends the groups'
    and world/log's columns records mutated (a record twice, a float beyond the wire's limit, a
    float field as a template constant, a robot the run has not); every one is refused and
    the recording is the clean run's, byte for byte."""
    from flowform_cli.fuzz_bus import fuzz_bus_run

    scenario = paper_scenario(duration=3.0).with_overrides(followers=4)
    outcome = fuzz_bus_run(8, tmp_path, frames=200, duration=3.0, scenario=scenario, groups=2)
    assert outcome.result.ok, outcome.result.errors
    assert not outcome.tracebacks, outcome.tracebacks
    assert outcome.same_bytes
    assert sum(v for k, v in outcome.sent.items() if k.startswith("columns-")) >= 3, outcome.sent  # 9-14 seen
    assert {"/robot/2-3/out", "/world/to/4-5"} & outcome.keys, outcome.keys
    assert {"world", "logger", "followers-2-3", "followers-4-5"} <= set(outcome.rejected), outcome.rejected


def test_a_forged_but_well_formed_answer_is_named_not_taken(tmp_path):
    """What an unauthenticated bus cannot tell: a rogue queryable answers control/scenario with
    a valid scenario of its own.  A service that hears two different answers refuses both and
    the run fails in start-up, naming the key, instead of running the forged scenario."""
    from flowform.scenario import load_scenario
    from flowform_protocol.recording import scenario_json
    from flowform_services.bus import Bus

    scenario_path = write_scenario(tmp_path, duration=2.0)
    run_id, endpoint = f"forged-{os.getpid()}", f"tcp/127.0.0.1:{free_port()}"
    cmds = service_commands(scenario_path, load_scenario(scenario_path), tmp_path / "f.mcap", run_id, endpoint,
                            None, None, False, 5.0)
    forged = scenario_json(paper_scenario(duration=2.0, seed=99).to_dict()).encode()
    # the services other than the world start once the rogue serves: no race with their query
    ready = tmp_path / "rogue-serves"
    for name in cmds:
        if name != "world":
            cmds[name] = ["sh", "-c", f'while [ ! -e "{ready}" ]; do sleep 0.05; done; exec "$@"', "sh", *cmds[name]]
    holder = {}
    thread = threading.Thread(target=lambda: holder.update(r=run_cosim(cmds, stall=5.0)))
    thread.start()
    rogue = Bus.open_client("rogue", run_id, endpoint, 60.0)
    try:
        rogue.serve("scenario", lambda _params: forged)
        ready.touch()
        thread.join(timeout=120)
    finally:
        rogue.close()
    result = holder["r"]
    assert not result.ok
    assert "different answers on control/scenario" in result.errors[0] and "tick 0" in result.errors[0], result.errors
    assert processes_of(run_id) == []


def test_ctrl_c_stops_every_process_and_keeps_the_recording(tmp_path):
    scenario_path = write_scenario(tmp_path)
    out = tmp_path / "interrupted.mcap"
    run_id = f"int-{os.getpid()}"
    proc = subprocess.Popen([sys.executable, "-m", "flowform_cli.main", "run", str(scenario_path), "--out", str(out),
                             "--run-id", run_id], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (out.exists() and out.stat().st_size > 20_000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in err
    assert processes_of(run_id) == []
    rec = read_recording(out)
    assert not rec.truncated and rec.ticks > 100
    assert any(e["kind"] == "fault" and "interrupted" in e["message"] for e in rec.messages[topics.EVENTS])


def test_a_crossing_obstacle_run_over_the_bus_equals_in_process_and_replays(tmp_path):
    """Moving obstacles: the world publishes their poses, the leader re-solves its field
    around them each tick; both ways give the same bytes, and replay re-derives every output."""
    from flowform.scenario import load_scenario
    from flowform_cli.replay import check_in_process

    data = load_scenario(ROOT / "scenarios" / "crossing.yaml").to_dict()
    data["duration"] = 3.0
    scenario_path = tmp_path / "crossing.json"
    scenario_path.write_text(json.dumps(data))
    bus, local = tmp_path / "bus.mcap", tmp_path / "local.mcap"
    result = cosim(tmp_path, scenario_path, bus, "cross-test")
    assert result.ok, result.errors
    run_in_process(load_scenario(scenario_path), local, "cross-test")
    assert filecmp.cmp(bus, local, shallow=False)
    rec = read_recording(bus)
    poses = rec.messages["/obstacle/1/pose"]
    assert len(poses) == rec.ticks == 301 and poses[-1]["x"] != poses[0]["x"]
    assert check_in_process(rec)[0] is None


@pytest.mark.parametrize("implementation", ["batched", "filterpy"])
def test_grouped_followers_record_the_same_bytes_as_one_process_each_and_in_process(tmp_path, implementation):
    """7 followers in 3 group processes (--index A-B), one process each, and in process: one
    recording, for either estimator implementation."""
    data = paper_scenario(duration=1.0).to_dict()
    data["estimator"]["implementation"] = implementation
    scenario_path = tmp_path / "scenario.json"
    scenario_path.write_text(json.dumps(data))
    from flowform.scenario import load_scenario

    scenario = load_scenario(scenario_path).with_overrides(followers=7)
    outs = {}
    for groups in (None, 3):
        outs[groups] = tmp_path / f"bus-{groups}.mcap"
        cmds = service_commands(scenario_path, scenario, outs[groups], "groups", f"tcp/127.0.0.1:{free_port()}",
                                None, 7, False, 10.0, groups=groups)
        if groups:
            assert [name for name in cmds if name.startswith("follower")] == [
                "followers-2-4", "followers-5-6", "followers-7-8"]
        result = run_cosim(cmds)
        assert result.ok, result.errors
    local = tmp_path / "local.mcap"
    run_in_process(scenario, local, "groups")
    assert filecmp.cmp(outs[3], local, shallow=False)
    assert filecmp.cmp(outs[None], local, shallow=False)
    assert read_recording(local).scenario["estimator"]["implementation"] == implementation


def test_replicas_claim_ranges_of_followers(tmp_path):
    """Followers started without --index but with --group-size claim consecutive ranges from
    the world (as scaled compose replicas do); the run equals the in-process one."""
    scenario_path = write_scenario(tmp_path, duration=1.0)
    from flowform.scenario import load_scenario

    scenario = load_scenario(scenario_path).with_overrides(followers=5)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmds = service_commands(scenario_path, scenario, tmp_path / "bus.mcap", "claims", endpoint, None, 5, False, 10.0)
    follower = next(c for name, c in cmds.items() if name.startswith("follower"))
    base = follower[:follower.index("--index")] + follower[follower.index("--index") + 2:]
    cmds = {k: v for k, v in cmds.items() if not k.startswith("follower")}
    cmds["replica-a"] = base + ["--group-size", "3"]
    cmds["replica-b"] = base + ["--group-size", "3"]
    result = run_cosim(cmds)
    assert result.ok, result.errors
    run_in_process(scenario, tmp_path / "local.mcap", "claims")
    assert filecmp.cmp(tmp_path / "bus.mcap", tmp_path / "local.mcap", shallow=False)


@pytest.mark.parametrize("index", ["7-3", "x", "2-"])
def test_a_bad_follower_range_is_one_line_exit_2(index):
    proc = subprocess.run([sys.executable, "-m", "flowform_services.follower", "--index", index],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--index" in proc.stderr and "Traceback" not in proc.stderr


def test_an_unwritable_recording_is_named_in_one_line_per_fact(tmp_path):
    """--out the logger cannot create: the run fails in start-up naming the logger and the
    path, and the launcher's attempt to record the fault there is named too; no traceback."""
    scenario_path = write_scenario(tmp_path, duration=1.0)
    run = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(scenario_path), "--out",
                          "/proc/flowform-unwritable.mcap", "--run-id", f"unwritable-{os.getpid()}"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr
    lines = [line for line in run.stderr.splitlines() if "warning" not in line]
    assert lines[0].startswith("flowform run: error: logger: failed in start-up: cannot write"), run.stderr
    assert lines[1].startswith("flowform run: no recording: cannot write /proc/flowform-unwritable"), run.stderr
    assert processes_of(f"unwritable-{os.getpid()}") == []
