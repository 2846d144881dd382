"""Shared fixtures: scenarios and recordings made once per test session."""

from __future__ import annotations

from pathlib import Path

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
