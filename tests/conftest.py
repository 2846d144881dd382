"""Shared fixtures: scenarios and recordings made once per test session."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from flowform.scenario import Scenario, load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"


def paper_scenario(**changes: object) -> Scenario:
    """The paper scenario with top-level keys replaced (e.g. duration=5.0)."""
    data = load_scenario(PAPER).to_dict()
    data.update(changes)
    return scenario_from_dict(data, "paper-test")


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory: pytest.TempPathFactory):
    """The full paper scenario, run in process once: (result, recording path)."""
    from flowform_cli.runner import run_in_process

    out = tmp_path_factory.mktemp("paper") / "paper.mcap"
    result = run_in_process(load_scenario(PAPER), out)
    return result, out


def strict_json(text: str) -> Any:
    """``json.loads`` that refuses NaN and Infinity, which are not JSON."""
    def refuse(name: str) -> None:
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def three_shapes_scenario() -> Scenario:
    """scenarios/walls.yaml with its straight wall made exactly straight (fitted with a segment;
    the file's is a slightly bent arc) and a closed rock added (a circle): one of every shape."""
    data = load_scenario(ROOT / "scenarios" / "walls.yaml").to_dict()
    data["duration"] = 1.0
    data["obstacles"][0]["points"] = [[20.0, y] for y in (-9.0, -6.0, -3.0, 0.0, 3.0)]
    rock = {"name": "rock", "closed": True,
            "points": [[37.0, 15.0], [35.5, 17.0], [33.0, 16.0], [33.5, 13.5], [36.0, 13.0]]}
    data["obstacles"].append(rock)
    return scenario_from_dict(data, "three-shapes")


@pytest.fixture(scope="session")
def three_shapes_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One second of :func:`three_shapes_scenario`, run in process."""
    from flowform_cli.runner import run_in_process

    out = tmp_path_factory.mktemp("three-shapes") / "three-shapes.mcap"
    run_in_process(three_shapes_scenario(), out)
    return out
