"""Campaign files (flowform_cli/campaign.py): expansion, seeds, run ids, bad input; one run
executed in process (no Dask); the sweep report's statistics."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from flowform.random_fields import random_field
from flowform.randomness import derive_seed
from flowform.scenario import scenario_from_dict
from flowform_cli.campaign import CampaignError, RunSpec, execute_run, expand, load_campaign
from flowform_cli.sweep_report import wilson_interval

ROOT = Path(__file__).resolve().parent.parent
TINY = {"name": "tiny", "seed": 5, "fields": {"count": 3, "obstacles": [1, 3], "length": 12},
        "set": {"tc": 0.05, "duration": 30, "followers": 1}, "axes": {"leader.planner": ["panel", "apf"]}}


def write(tmp_path: Path, data: dict, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_expansion_order_seeds_and_ids_are_fixed(tmp_path):
    first = load_campaign(write(tmp_path, TINY))
    again = load_campaign(write(tmp_path, TINY, "d.yaml"))
    assert [r.run_id for r in first.runs] == [r.run_id for r in again.runs]
    assert len({r.run_id for r in first.runs}) == len(first.runs) == 6
    assert [(r.params["field"], r.params["leader.planner"]) for r in first.runs] == [
        (0, "panel"), (0, "apf"), (1, "panel"), (1, "apf"), (2, "panel"), (2, "apf")]
    for run in first.runs:
        f = run.params["field"]
        assert run.params["field_seed"] == derive_seed(5, "campaign-field", f)
        # both planners of a field get the same noise seed (common random numbers)
        assert run.params["seed"] == run.scenario["seed"] == derive_seed(5, "campaign-run", f, 0)
        # the field is random_field's, through the campaign's parameters; only the set keys differ
        field = random_field(run.params["field_seed"], (1, 3), length=12.0)
        assert run.scenario["obstacles"] == scenario_from_dict(field).data["obstacles"]
        assert run.scenario["tc"] == 0.05 and len(run.scenario["formation"]["followers"]) == 1
        assert run.scenario["leader"].get("planner", "panel") == run.params["leader.planner"]
    assert len({r.params["seed"] for r in first.runs}) == 3
    other = load_campaign(write(tmp_path, {**TINY, "seed": 6}, "e.yaml"))
    assert not {r.run_id for r in other.runs} & {r.run_id for r in first.runs}


def test_axes_over_field_parameters_any_scenario_key_and_a_base_scenario(tmp_path):
    data = {"name": "mixed", "seed": 1, "base": str(ROOT / "scenarios" / "paper.yaml"),
            "fields": {"seeds": [3]}, "set": {"duration": 20},
            "axes": {"field.obstacles": [[1, 1], [5, 6]], "estimator.bearing_noise_var": [0.01, 0.05],
                     "obstacle_model": ["circle", "outline"]}, "repeats": 2}
    c = load_campaign(write(tmp_path, data))
    assert len(c.runs) == 2 * 2 * 2 * 2
    run = c.runs[0]
    assert run.params["field_seed"] == 3 and len(run.scenario["obstacles"]) == 1
    paper = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())
    assert run.scenario["robot"] == {key: paper["robot"][key] for key in ("radius", "safety_margin")}
    assert run.scenario["estimator"]["bearing_noise_var"] == 0.01
    assert len(c.runs[8].scenario["obstacles"]) in (5, 6)  # field.obstacles = [5, 6]
    assert c.runs[0].params["seed"] != c.runs[1].params["seed"]  # repeats: other noise
    # the base's team (3 robots of paper.yaml) on the generated field
    assert len(run.scenario["formation"]["followers"]) == 2


@pytest.mark.parametrize(("change", "message"), [
    ({"axes": {"leader.planer": ["apf"]}}, r"leader.planer: unknown key \(did you mean 'planner'\?\)"),
    ({"axes": {"leader.planner": ["apff"]}}, r"leader.planner: unknown planner 'apff'"),
    ({"fields": {"count": 0}}, r"fields.count: expected an integer >= 1"),
    ({"fields": {"count": 2, "clutter": 3}}, r"fields.clutter: unknown key"),
    ({"axes": {"field.spred": [3]}}, r"field.spred: unknown field key"),
    ({"axes": {"leader.planner": []}}, r"axes.leader.planner: expected a non-empty list"),
    ({"axes": {"seed": [1, 2]}}, r"seed: is set by the campaign"),
    ({"sed": 3}, r"sed: unknown key"),
    ({"set": {"tc": -1}}, r"tc: must be >= 0.0001, got -1"),
])
def test_a_bad_campaign_is_one_line_naming_the_key(tmp_path, change, message):
    data = {**TINY, **change}
    with pytest.raises(CampaignError, match=message):
        load_campaign(write(tmp_path, data))


def test_the_command_refuses_a_bad_campaign_with_exit_2_and_one_line(tmp_path):
    path = write(tmp_path, {**TINY, "axes": {"leader.planner": ["apff"]}})
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "sweep", str(path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "leader.planner: unknown planner 'apff'" in lines[0], proc.stderr
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "sweep", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--out DIR is required" in proc.stderr


@pytest.mark.slow
def test_one_run_gives_every_report_key_and_a_crash_is_a_row(tmp_path):
    c = expand(TINY, tmp_path / "tiny.yaml")
    result = execute_run(c.runs[0], keep_recording=True)
    row = result["row"]
    assert row["status"] in ("ok", "failed") and row["error"] is None
    for key in ("goal_reached", "time_to_goal", "min_clearance", "collisions", "ticks", "outcome",
                "followers.2.max_bearing_estimation_error", "followers.2.rms_distance_error",
                "robots.1.min_clearance", "path_length", "path_ratio", "worst.max_distance_estimation_error"):
        assert key in row, key
    assert row["path_length"] >= row["straight_line"] == pytest.approx(12.0)
    assert result["mcap"][:5] == b"\x89MCAP"
    broken = RunSpec(0, "broken", {}, {**c.runs[0].scenario, "tc": "fast"})
    crashed = execute_run(broken)["row"]
    assert crashed["status"] == "crashed" and "tc: expected a number" in crashed["error"]


def test_wilson_interval_matches_the_closed_form_values():
    # Wilson (1927) intervals: 0/10 -> (0, 0.2775), 5/10 -> (0.2366, 0.7634), 10/10 -> (0.7225, 1)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.72247, 1.0), abs=1e-5)
    low, high = wilson_interval(180, 200)
    assert low < 0.9 < high and high - low < 0.1
