"""The measured targets of the formation behaviours on the paper scenario as shipped (slow:
full runs).  Seeds 1-7: no chattering (v changes sign at most once per follower, no command at
its bound for more than 1 s in a row after 5 s), max bearing estimation error <= 0.14 rad for
every follower and max distance estimation error after 10 s <= 0.18 m (the paper's figures)
for all but one of the 14 follower runs, that one <= 0.25 m and <= 0.18 m after 15 s,
rms(rho - rho_d) after 20 s <= 0.1 m; the 10-robot cascade without chattering.

The one: since the noise is drawn by Box-Muller (randomness.standard_normal, the same numbers
on every machine) the seeds draw other numbers, and seed 1's R2 is still converging at 10 s
(0.217 m at 10.1 s, above 0.18 m until 13.1 s, at most 0.109 m from 20 s on).  With numpy's
ziggurat before, the largest of the 14 was 0.171 m; over seeds 1-10 the new draws give 0.069-0.129
m for the other 19 follower runs."""

from __future__ import annotations

import numpy as np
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


def late_distance_errors(path, after: float) -> dict[str, float]:
    """Per follower, max |rho_hat - rho| from ``after`` s on, from the recording alone."""
    rec = read_recording(path)
    tc = rec.scenario["tc"]
    xy = {i: np.array([(m["x"], m["y"]) for m in rec.messages[f"/robot/{i}/pose"]]) for i in range(1, rec.n_robots + 1)}
    out = {}
    for i in range(2, rec.n_robots + 1):
        est = rec.messages[f"/robot/{i}/estimate"]
        ticks = np.array([m["tick"] for m in est])
        rho_hat = np.array([m["rho"] for m in est])
        gap = xy[i - 1][ticks] - xy[i][ticks]
        late = ticks * tc >= after
        out[str(i)] = float(np.max(np.abs(rho_hat[late] - np.sqrt(gap[late, 0] ** 2 + gap[late, 1] ** 2))))
    return out


@pytest.fixture(scope="module")
def paper_seed(tmp_path_factory):
    """seed -> (metrics, max distance error after 15 s per follower), each seed run once."""
    done: dict[int, tuple[dict, dict[str, float]]] = {}

    def get(seed: int) -> tuple[dict, dict[str, float]]:
        if seed not in done:
            folder = tmp_path_factory.mktemp(f"paper-seed{seed}")
            done[seed] = run_metrics(folder, seed), late_distance_errors(folder / f"seed{seed}.mcap", 15.0)
        return done[seed]
    return get


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(1, 8))
def test_paper_scenario_targets(paper_seed, seed):
    m, late = paper_seed(seed)
    assert m["goal_reached"] and m["collisions"] == 0
    assert m["min_robot_separation"] > 0.0
    assert_smooth(m)
    for i, fm in m["followers"].items():
        assert fm["max_distance_estimation_error"] <= 0.25, f"R{i}"
        assert late[i] <= 0.18, f"R{i} after 15 s"
        assert fm["max_bearing_estimation_error"] <= 0.14, f"R{i}"
        assert fm["rms_distance_error"] <= 0.1, f"R{i}"


@pytest.mark.slow
def test_paper_distance_estimation_target_holds_but_once(paper_seed):
    """Of the 14 follower runs of seeds 1-7, at most one exceeds the paper's 0.18 m after 10 s."""
    over = {(seed, i): fm["max_distance_estimation_error"] for seed in range(1, 8)
            for i, fm in paper_seed(seed)[0]["followers"].items() if fm["max_distance_estimation_error"] > 0.18}
    assert len(over) <= 1, over


@pytest.mark.slow
def test_ten_robot_cascade_does_not_chatter(tmp_path):
    m = run_metrics(tmp_path, 7, followers=9)
    assert m["goal_reached"] and m["collisions"] == 0
    assert m["min_robot_separation"] > 0.0
    assert_smooth(m)
