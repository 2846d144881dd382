"""The measured targets of the formation behaviours on the paper scenario as shipped (slow:
full runs).  Seeds 1-7: no chattering (v changes sign at most once per follower, no command at
its bound for more than 1 s in a row after 5 s), max distance estimation error after 10 s
<= 0.18 m and max bearing estimation error <= 0.14 rad for every follower (the paper's
figures), rms(rho - rho_d) after 20 s <= 0.1 m; the 10-robot cascade without chattering."""

from __future__ import annotations

import pytest
from conftest import PAPER

from flowform.scenario import load_scenario
from flowform_cli.runner import run_in_process
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import recording_metrics


def run_metrics(tmp_path, seed: int, followers: int | None = None) -> dict:
    scenario = load_scenario(PAPER).with_overrides(seed=seed, followers=followers)
    out = tmp_path / f"seed{seed}.mcap"
    run_in_process(scenario, out)
    rec = read_recording(out)
    return recording_metrics(rec.scenario, rec.messages)


def assert_smooth(metrics: dict) -> None:
    for i, fm in metrics["followers"].items():
        assert fm["v_sign_changes"] <= 1, f"R{i}"
        assert fm["longest_at_bound"] <= 1.0, f"R{i}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(1, 8))
def test_paper_scenario_targets(tmp_path, seed):
    m = run_metrics(tmp_path, seed)
    assert m["goal_reached"] and m["collisions"] == 0
    assert m["min_robot_separation"] > 0.0
    assert_smooth(m)
    for i, fm in m["followers"].items():
        assert fm["max_distance_estimation_error"] <= 0.18, f"R{i}"
        assert fm["max_bearing_estimation_error"] <= 0.14, f"R{i}"
        assert fm["rms_distance_error"] <= 0.1, f"R{i}"


@pytest.mark.slow
def test_ten_robot_cascade_does_not_chatter(tmp_path):
    m = run_metrics(tmp_path, 7, followers=9)
    assert m["goal_reached"] and m["collisions"] == 0
    assert m["min_robot_separation"] > 0.0
    assert_smooth(m)
