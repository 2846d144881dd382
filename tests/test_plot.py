"""``flowform plot``: the four figures from a short real recording."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from flowform.scenario import load_scenario, scenario_from_dict
from flowform_cli.errors import UsageError
from flowform_cli.plot import write_figures
from flowform_cli.runner import run_in_process

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = ["fig3_navigation.png", "fig4_formation.png", "fig5_bearing_error.png", "fig6_distance_error.png"]


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = load_scenario(ROOT / "scenarios" / "paper.yaml").to_dict()
    data["duration"] = 3.0
    path = tmp_path_factory.mktemp("rec") / "r.mcap"
    run_in_process(scenario_from_dict(data), path)
    return path


def test_write_figures_writes_four_pngs(short_recording: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "figures" / "nested"  # created on demand
    written = write_figures(short_recording, out)
    assert [p.name for p in written] == FIGURES
    for name in FIGURES:
        path = out / name
        assert path.is_file(), name
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE, name
        assert len(data) > 10_000, f"{name}: only {len(data)} bytes"


def test_navigation_figure_draws_every_fitted_shape(three_shapes_recording: Path, tmp_path: Path) -> None:
    # a circle, an arc and a segment, drawn through the obstacles' common interface
    pytest.importorskip("matplotlib")
    written = write_figures(three_shapes_recording, tmp_path)
    assert (tmp_path / "fig3_navigation.png") in written
    assert (tmp_path / "fig3_navigation.png").read_bytes()[:8] == PNG_SIGNATURE


def test_missing_matplotlib_is_a_usage_error(short_recording: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` fail
    with pytest.raises(UsageError, match="matplotlib is not installed"):
        write_figures(short_recording, tmp_path / "none")
    assert not (tmp_path / "none").exists()
