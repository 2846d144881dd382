"""Seeded fuzzing of every input path through the real entry point (flowform_cli/fuzz.py):
mutated scenario files, corrupted and crafted recordings, random flags and bad compose files.
Each case must end with no traceback, no hang, no internal error, no printed warning and at
most one line on stderr; every refusal is exit code 2.  A few cases run as real processes.

The full volumes (5 000 scenarios, 1 000 recordings, 300 flag sets) run outside the suite:
``python -m flowform_cli.fuzz``."""

from __future__ import annotations

import random

import pytest

from flowform_cli import fuzz

TIMEOUT = 60.0  # s per case: a hang, not slowness, on a loaded machine


def _check(outcomes: list[tuple[fuzz.Outcome, str]], refused_code: int = 2) -> None:
    bad = [(o.verdict(), " ".join(o.argv), note, o.traceback or o.stderr.strip()[:300], o.warned[:2])
           for o, note in outcomes if o.verdict() != "ok"]
    assert not bad, bad[:5]
    # the command refused these: with exit 2, and never by accepting changed message bytes
    assert all(o.code in (0, 1, refused_code) for o, _ in outcomes), [(o.argv, o.code) for o, _ in outcomes]
    assert not [o for o, note in outcomes if note == "changed-accepted"]
    assert sum(o.code == refused_code for o, _ in outcomes) > len(outcomes) // 2  # most inputs are bad


def test_fuzzed_scenario_files_fail_in_one_line(tmp_path):
    _check(list(fuzz.fuzz_scenarios(80, seed=11, work=tmp_path, timeout=TIMEOUT)))


@pytest.mark.slow  # plot and view take seconds each
def test_corrupted_and_crafted_recordings_fail_in_one_line(tmp_path):
    _check(list(fuzz.fuzz_recordings(50, seed=12, work=tmp_path, timeout=TIMEOUT)))


def test_random_flags_and_compose_files_fail_in_one_line(tmp_path):
    _check(list(fuzz.fuzz_flags(120, seed=13, work=tmp_path, timeout=TIMEOUT)))


@pytest.mark.slow
def test_real_processes_fail_in_one_line(tmp_path):
    """The same generators through `python -m flowform_cli.main`: what a user sees."""
    rng = random.Random(14)
    outcomes = []
    for k in range(4):
        path = tmp_path / f"s{k}.yaml"
        path.write_bytes(fuzz.scenario_case(rng))
        outcomes.append((fuzz.run_subprocess(fuzz.scenario_argv(rng, path, tmp_path / "run.mcap"), TIMEOUT), "s"))
        rec = tmp_path / f"r{k}.mcap"
        kind = fuzz.recording_case(rng, rec)
        outcomes.append((fuzz.run_subprocess(fuzz.recording_argv(rng, rec, tmp_path), TIMEOUT), kind))
        outcomes.append((fuzz.run_subprocess(fuzz.flag_argv(rng, tmp_path), TIMEOUT), "flags"))
    bad = [(o.verdict(), o.argv, o.stderr[-300:]) for o, _ in outcomes if o.verdict() != "ok"]
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "service", "seed", "startup"), [
    ("SIGKILL", "world", 1, None), ("SIGKILL", "logger", 2, None), ("SIGKILL", "follower-3", 3, None),
    ("SIGSTOP", "follower-2", 4, None), ("SIGKILL", "logger", 5, True),
])
def test_a_killed_or_stopped_service_is_named_with_its_tick(tmp_path, sig, service, seed, startup):
    """The fault path of the harness (flowform_cli/fuzz_faults.py), a few trials: the signal at
    a seeded moment (start-up or a tick); detected within 2 s of a kill or the tick timeout of
    a stop, the service and the tick named, no process left, a readable recording that holds
    the fault naming the service (a logger killed in start-up included)."""
    import json
    import signal

    from flowform.scenario import load_scenario
    from flowform_cli.fuzz_faults import run_trial

    scenario = load_scenario(fuzz.ROOT / "scenarios" / "paper.yaml").with_overrides(duration=10.0)
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(scenario.to_dict()))
    trial = run_trial(seed, random.Random(seed), tmp_path, scenario, path, 3.0, getattr(signal, sig), service,
                      startup)
    assert trial.ok, trial.line()
