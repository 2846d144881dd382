"""``flowform panels``: the report names each obstacle's fitted shape, as text and strict JSON."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import ROOT, strict_json, three_shapes_scenario

from flowform_cli.panels import print_panels


def test_panels_json_on_walls_is_strict_and_names_the_shapes() -> None:
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "panels", "scenarios/walls.yaml", "--json"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = strict_json(proc.stdout)
    assert [(o["name"], o["model"], o["kind"]) for o in report["obstacles"]] == [
        ("straight-wall", "circle", "arc"), ("curved-wall", "circle", "arc")]
    for o in report["obstacles"]:
        assert set(o) >= {"center", "fitted_radius", "start_angle", "end_angle", "panels", "circulation"}
        assert len(o["panels"]) == 24


def test_panels_reports_every_shape(capsys: pytest.CaptureFixture[str]) -> None:
    scenario = three_shapes_scenario()
    assert print_panels(scenario, as_json=True) == 0
    shapes = {o["name"]: o for o in strict_json(capsys.readouterr().out)["obstacles"]}
    assert {name: o["kind"] for name, o in shapes.items()} == {
        "straight-wall": "segment", "curved-wall": "arc", "rock": "circle"}
    # a segment has its endpoints (in outline order), no angles and no infinite radius
    wall = shapes["straight-wall"]
    assert "fitted_radius" not in wall and "start_angle" not in wall
    assert wall["start"] == pytest.approx([20.0, -9.0]) and wall["end"] == pytest.approx([20.0, 3.0])
    assert set(shapes["rock"]) >= {"center", "fitted_radius"}
    assert set(shapes["curved-wall"]) >= {"center", "fitted_radius", "start_angle", "end_angle"}

    assert print_panels(scenario) == 0
    text = capsys.readouterr().out
    assert "straight-wall: least-squares segment (collinear points): from (20.000, -9.000) to (20.000, 3.000)" in text
    assert "curved-wall: least-squares arc: centre" in text
    assert "rock: least-squares circle: centre" in text
