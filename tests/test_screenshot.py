"""`flowform view --screenshot`: the real Rerun viewer (headless, rendering with Vulkan; on a
machine without a GPU Mesa's llvmpipe) renders the default layout of a recording to a PNG,
and the picture shows it: the light map with its field and panels, the light formation view
with the three robots' colours, the dark plots with their lines, and a formation that moves
with the time cursor.

Skipped, saying why, where no Vulkan driver is installed; with ``CI`` set it fails instead
(.ci/viewer.sh installs mesa-vulkan-drivers).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "recordings" / "paper-5s.mcap"
W, H = 1600, 1000
# interior boxes (x0, x1, y0, y1) of the default layout at 1600x1000: map and formation view
# side by side on top (shares 3:2), plots below
MAP, FORMATION, PLOTS = (50, 900, 100, 500), (1000, 1550, 100, 500), (50, 1550, 620, 920)
TAB10 = {"R1": (31, 119, 180), "R2": (255, 127, 14), "R3": (44, 160, 44)}
PANEL = (192, 57, 43)


def _problem() -> str | None:
    try:
        import rerun  # noqa: F401
    except ImportError as exc:
        return f"rerun-sdk is not importable ({exc}): pip install 'flowform[viewer]'"
    from flowform_rerun.session import vulkan_driver_problem

    return vulkan_driver_problem()


@pytest.fixture(scope="module")
def need_renderer() -> None:
    problem = _problem()
    if problem:
        if os.environ.get("CI"):
            pytest.fail(f"{problem}; CI is set, so the screenshot test must run (.ci/viewer.sh)")
        pytest.skip(f"cannot render the viewer here: {problem}")


def _headless_viewers() -> set[int]:
    """Pids of headless Rerun viewers running from this interpreter's environment."""
    pids = set()
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--headless" in cmd and any(sys.prefix.encode() in part and part.endswith(b"rerun") for part in cmd):
            pids.add(int(proc.name))
    return pids


def _shot(tmp_path: Path, at: float) -> np.ndarray:
    from PIL import Image

    before = _headless_viewers()
    out = tmp_path / f"view-{at:g}.png"
    proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", "view", str(GOLDEN), "--screenshot", str(out),
                           "--time", str(at)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == f"{out}: the viewer at t = {at:.2f} s of sim time, 1600x1000, 501 ticks"
    assert _headless_viewers() <= before, "the headless viewer (or its child) was left running"
    return np.asarray(Image.open(out).convert("RGB")).astype(int)


def _box(im: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    x0, x1, y0, y1 = box
    return im[y0:y1, x0:x1]


def _count(region: np.ndarray, color: tuple[int, int, int], tol: int = 60) -> int:
    """Pixels near ``color`` or near it drawn translucent (alpha 170/255) on the light background."""
    c = np.array(color)
    blended = (170 * c + 85 * 250) / 255
    near = (np.abs(region - c).sum(axis=2) < tol) | (np.abs(region - blended).sum(axis=2) < tol)
    return int(near.sum())


@pytest.mark.slow
def test_screenshot_shows_the_layout(need_renderer: None, tmp_path: Path) -> None:
    early, late = _shot(tmp_path, 0.5), _shot(tmp_path, 4.5)
    assert early.shape == (H, W, 3)
    lum = early.mean(axis=2)
    assert lum.std() > 30, "a nearly uniform picture"

    for im in (early, late):
        # the map: light background (not the dark loading or welcome screen), field arrows
        # (blue-grey), the obstacles' panels (red)
        m = _box(im, MAP)
        assert m.mean() > 200
        bluish = (m[..., 2] - m[..., 0] > 40) & (m[..., 2] < 235)
        assert bluish.sum() > 2000, "no flow field on the map"
        assert _count(m, PANEL) > 300, "no obstacle panels on the map"
        # the formation view: light, with each robot's colour (discs, rays, slots, ellipses)
        f = _box(im, FORMATION)
        assert f.mean() > 200
        for name, color in TAB10.items():
            assert _count(f, color) > 30, f"{name} is not drawn in the formation view"
        # the plots: the viewer's dark theme with the followers' lines
        p = _box(im, PLOTS)
        assert p.mean() < 80
        assert _count(p, TAB10["R2"]) > 300 and _count(p, TAB10["R3"]) > 300, "no series lines"
    # the time cursor moves the picture: the formation closes up between 0.5 s and 4.5 s
    diff = np.abs(_box(early, FORMATION) - _box(late, FORMATION)).sum(axis=2) > 60
    assert diff.sum() > 500
