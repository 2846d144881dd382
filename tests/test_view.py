"""``flowform view``: a recording converted to Rerun (rerun-sdk 0.41) and read back.

The .rrd files are read back with ``rerun.chunk.RrdReader`` (chunks: entity path, static or
not, rows, Arrow record batches) and checked with the ``rerun`` CLI next to the interpreter
(``rrd verify``, ``rrd compare --unordered``).  Without rerun-sdk these tests are skipped,
except when ``CI`` is set: then they fail.  The "not installed" message is checked in a
subprocess that hides rerun, so it runs either way.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform_protocol import topics
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import pose_array, true_relative_states
from flowform_rerun.layout import FORMATION_TITLE

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "recordings" / "paper-5s.mcap"
OTHER = ROOT / "recordings" / "walls-5s.mcap"
RERUN_CLI = Path(sys.executable).parent / "rerun"
MISSING = "flowform view: error: rerun-sdk is not installed: pip install 'flowform[viewer]'"

try:
    import rerun as rr
    from rerun.chunk import RrdReader

    RERUN_PROBLEM = None if RERUN_CLI.exists() else f"no rerun CLI at {RERUN_CLI}"
except ImportError as exc:
    rr = RrdReader = None
    RERUN_PROBLEM = f"rerun-sdk is not importable ({exc})"


@pytest.fixture(scope="module")
def need_rerun() -> None:
    if RERUN_PROBLEM:
        if os.environ.get("CI"):
            pytest.fail(f"{RERUN_PROBLEM}; CI is set, so the viewer tests must run")
        pytest.skip(f"{RERUN_PROBLEM}: pip install 'flowform[viewer]'")


def _flowform(*args: str, code: str | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", code, *args] if code else [sys.executable, "-m", "flowform_cli.main", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def _rerun(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN_CLI), *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def converted(need_rerun: None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """recordings/paper-5s.mcap converted through the command line."""
    out = tmp_path_factory.mktemp("view") / "paper-5s.rrd"
    proc = _flowform("view", "recordings/paper-5s.mcap", "--save", str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 0
    assert "1503 pose samples" in proc.stdout
    return out


def _chunks(rrd: Path) -> list[Any]:
    return RrdReader(rrd).stream().to_chunks()


def _contents(rrd: Path) -> dict[tuple[str, str, int | None], Any]:
    """(entity, component, tick or None for static) -> value, for every component cell."""
    out: dict[tuple[str, str, int | None], Any] = {}
    for chunk in _chunks(rrd):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        ticks = batch.column("tick").to_pylist() if "tick" in names else [None] * batch.num_rows
        for name in names:
            if ":" in name:   # component columns are "Archetype:field"
                for tick, value in zip(ticks, batch.column(name).to_pylist(), strict=True):
                    out[(chunk.entity_path, name, tick)] = value
    return out


def _series(contents: dict, entity: str, component: str) -> dict[int, Any]:
    return {t: v for (e, c, t), v in contents.items() if e == entity and c == component and t is not None}


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _world(leader_pose: np.ndarray, local: np.ndarray) -> np.ndarray:
    """A point of the formation view (leader frame, heading up) back in the world."""
    turn = np.pi / 2 - leader_pose[2]
    c, s = np.cos(-turn), np.sin(-turn)
    return leader_pose[:2] + np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])


# -- the .rrd written by the command line ----------------------------------------------------

def test_rrd_verifies(converted: Path) -> None:
    proc = _rerun("rrd", "verify", str(converted))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_rrd_holds_the_entities_and_every_pose(converted: Path) -> None:
    rec = read_recording(GOLDEN)
    chunks = _chunks(converted)
    entities = {c.entity_path for c in chunks}
    expected = {"/map", "/map/field", "/map/plan", "/map/goal", "/map/goal/capture", "/map/source", "/map/sink",
                "/events", "/info", "/formation"}
    for name in ("rock", "ridge"):
        expected |= {f"/map/obstacles/{name}/{leaf}"
                     for leaf in ("outline", "name", "fit", "panels", "vortices", "collocation")}
    for i in (1, 2, 3):
        expected |= {f"/map/robots/{i}/{leaf}" for leaf in ("pose", "body", "trail", "path")}
        expected |= {f"/formation/robots/{i}/{leaf}" for leaf in ("disc", "heading", "label")}
        expected |= {f"/series/{i}/cmd/v", f"/series/{i}/cmd/omega"}
    for i in (2, 3):
        expected |= {f"/formation/bearing/{i}", f"/formation/slot/{i}", f"/formation/estimate/{i}",
                     f"/formation/estimate/{i}/ellipse"}
        expected |= {f"/series/{i}/{leaf}" for leaf in ("bearing_error", "distance_error", "bearing_2sigma",
                                                          "distance_2sigma", "formation/rho", "formation/phi",
                                                          "observability")}
    assert expected <= entities, sorted(expected - entities)

    static = {c.entity_path for c in chunks if c.is_static}
    assert {"/map/field", "/map/plan", "/map/obstacles/rock/outline", "/info"} <= static
    rows: dict[str, int] = {}
    for c in chunks:
        if not c.is_static:
            assert set(c.timeline_names) == {"tick", "sim_time"}, c.entity_path
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    for i in (1, 2, 3):
        assert rows[f"/map/robots/{i}/pose"] == len(rec.messages[topics.pose(i)]) == 501
        assert rows[f"/map/robots/{i}/body"] == 501
        assert rows[f"/series/{i}/cmd/v"] == len(rec.messages[topics.cmd(i)])
        assert rows[f"/map/robots/{i}/trail"] == 51          # every 10th tick of 0..500
    for i in (2, 3):
        assert rows[f"/series/{i}/bearing_error"] == len(rec.messages[topics.estimate(i)])
        for leaf in (f"bearing/{i}", f"slot/{i}", f"estimate/{i}", f"estimate/{i}/ellipse"):
            assert rows[f"/formation/{leaf}"] == 51           # every 10th tick, as the trails
    assert rows["/events"] == len(rec.messages[topics.EVENTS]) == 2

    contents = _contents(converted)
    poses = _series(contents, "/map/robots/2/pose", "Points2D:positions")
    assert sorted(poses) == [m["tick"] for m in rec.messages[topics.pose(2)]]
    truth = pose_array(rec.messages, 2)
    got = np.array([poses[t][0] for t in sorted(poses)])
    assert np.allclose(got, truth[:, :2], atol=1e-4)       # positions are float32
    events = _series(contents, "/events", "TextLog:text")
    assert events[0] == ["start (world): 3 robots, tc=0.01 s"]


def test_map_draws_and_labels_every_fitted_shape(need_rerun: None, three_shapes_recording: Path,
                                                tmp_path: Path) -> None:
    from flowform_cli.view import save_rrd

    out = tmp_path / "three-shapes.rrd"
    save_rrd(three_shapes_recording, out)
    contents = _contents(out)
    labels = {name: contents[(f"/map/obstacles/{name}/fit", "LineStrips2D:labels", None)][0]
              for name in ("straight-wall", "curved-wall", "rock")}
    assert labels == {"straight-wall": "fit: segment 12.00 m", "curved-wall": "fit: arc r=12.91 m",
                      "rock": "fit: circle r=2.13 m"}
    wall = contents[("/map/obstacles/straight-wall/fit", "LineStrips2D:strips", None)][0]
    assert np.allclose(wall, [[20.0, -9.0], [20.0, 3.0]])  # the segment's two endpoints


MAP_VIEW_PIXELS = (0.6 * 1600, 0.55 * 1000)   # the map's share of a 1600x1000 viewer
CHAR_PIXELS, LINE_PIXELS = 7.5, 18.0           # a label box: about 7.5 px a character, 18 px high


@pytest.mark.parametrize("scenario_file", ["paper.yaml", "walls.yaml", "clutter.yaml", "crossing.yaml"])
def test_map_labels_are_few_and_do_not_overlap(need_rerun: None, tmp_path: Path, scenario_file: str) -> None:
    """The map shows only obstacle names and the goal; panels, fits, flow elements, the plan and
    robots keep their labels for hover; at the default zoom no two shown labels overlap."""
    from flowform.scenario import load_scenario
    from flowform_rerun.layout import default_blueprint
    from flowform_rerun.scene import SceneLogger

    scenario = load_scenario(ROOT / "scenarios" / scenario_file)
    path = tmp_path / "scene.rrd"
    stream = rr.RecordingStream("flowform", recording_id="labels", send_properties=False)
    stream.save(path, default_blueprint=default_blueprint(scenario.to_dict()))
    SceneLogger(stream).log_static(scenario.to_dict())
    stream.flush()
    stream.disconnect()
    contents = _contents(path)
    shown = [e for (e, c, t), v in contents.items() if c.endswith(":show_labels") and v == [True]]
    assert all(e.startswith("/formation/") or e.endswith("/name") for e in shown), shown
    names = {label for e in shown if e.startswith("/map/obstacles/")
             for label in contents[(e, "Points2D:labels", None)]}
    assert names == {name for ob in scenario.obstacles() for name in ob.names}
    for e in ("/map/obstacles/rock/panels", "/map/obstacles/rock/fit", "/map/plan", "/map/sink"):
        if (e, "LineStrips2D:labels", None) in contents or (e, "Points2D:labels", None) in contents:
            assert e not in shown   # labelled, for hover

    bounds = _blueprint_views(path)
    bounds = next(v["VisualBounds2D:range"] for v in bounds.values() if v["ViewBlueprint:display_name"] == "Map")
    scale = min(MAP_VIEW_PIXELS[0] / np.ptp(bounds["x_range"]), MAP_VIEW_PIXELS[1] / np.ptp(bounds["y_range"]))
    boxes = []
    for e in (e for e in shown if e.startswith("/map/")):
        for (x, y), label in zip(contents[(e, "Points2D:positions", None)], contents[(e, "Points2D:labels", None)],
                                 strict=True):
            boxes.append((label, x * scale, y * scale, CHAR_PIXELS * len(label) + 8))
    for a, (la, xa, ya, wa) in enumerate(boxes):
        for lb, xb, yb, wb in boxes[a + 1:]:
            apart = abs(xa - xb) > 0.5 * (wa + wb) or abs(ya - yb) > LINE_PIXELS
            assert apart, f"labels '{la}' and '{lb}' overlap at the default zoom"


def test_sim_time_is_tick_times_tc(converted: Path) -> None:
    for chunk in _chunks(converted):
        if chunk.entity_path == "/map/robots/1/pose" and not chunk.is_static:
            batch = chunk.to_record_batch()
            ticks = np.array(batch.column("tick").to_pylist())
            ns = batch.column("sim_time").cast("int64").to_numpy()
            assert np.array_equal(ns, ticks * 10_000_000)     # tc = 0.01 s, in the MCAP's nanoseconds
            return
    pytest.fail("no temporal chunk for /map/robots/1/pose")


def test_series_and_map_decorations_follow_the_conventions(converted: Path) -> None:
    rec = read_recording(GOLDEN)
    scenario = rec.scenario
    contents = _contents(converted)
    for i, spec in zip((2, 3), scenario["formation"]["followers"], strict=True):
        truth = true_relative_states(rec.messages, i)
        est = rec.messages[topics.estimate(i)]
        bearing = _series(contents, f"/series/{i}/bearing_error", "Scalars:scalars")
        distance = _series(contents, f"/series/{i}/distance_error", "Scalars:scalars")
        expected_phi = np.asarray(wrap(np.array([m["phi"] for m in est]) - truth[:, 1]))
        expected_rho = np.array([m["rho"] for m in est]) - truth[:, 0]
        assert np.allclose([bearing[m["tick"]][0] for m in est], expected_phi, atol=1e-12)
        assert np.allclose([distance[m["tick"]][0] for m in est], expected_rho, atol=1e-12)
        formation = _series(contents, f"/series/{i}/formation/rho", "Scalars:scalars")
        assert np.allclose([formation[k][0] for k in range(len(truth))], truth[:, 0] - spec["distance"])

        # The formation view is in the leader's frame: back in the world, the slot (a ring of
        # the robot's radius) seen with the follower's heading has its leader at (rho_d, phi_d),
        # the ray joins follower and leader, and the estimate sits at (rho_hat, phi_hat).
        lead, foll, leader = pose_array(rec.messages, i - 1), pose_array(rec.messages, i), pose_array(rec.messages, 1)
        radius = scenario["robot"]["radius"]
        slots = _series(contents, f"/formation/slot/{i}", "LineStrips2D:strips")
        assert sorted(slots) == list(range(0, 501, 10))
        for k, value in slots.items():
            ring = np.array(value[0])
            centre = _world(leader[k], ring[:-1].mean(axis=0))
            assert np.allclose(np.hypot(*(ring - ring[:-1].mean(axis=0)).T), radius, atol=1e-4)
            rho, phi, _ = relative_state(lead[k], np.array([*centre, foll[k, 2]]))
            assert rho == pytest.approx(spec["distance"], abs=1e-4)
            assert wrap(phi - spec["bearing"]) == pytest.approx(0.0, abs=1e-4)
        rays = _series(contents, f"/formation/bearing/{i}", "LineStrips2D:strips")
        ends = [_world(leader[250], np.array(p)) for p in rays[250][0]]
        assert np.allclose(ends, [foll[250, :2], lead[250, :2]], atol=1e-4)
        seen = _series(contents, f"/formation/estimate/{i}", "Points2D:positions")
        by_tick = {m["tick"]: m for m in est}
        for k in (0, 250, 500):
            rho, phi, _ = relative_state(np.array([*_world(leader[k], np.array(seen[k][0])), 0.0]), foll[k])
            assert rho == pytest.approx(by_tick[k]["rho"], abs=1e-4)
            assert wrap(phi - by_tick[k]["phi"]) == pytest.approx(0.0, abs=1e-4)

    # The leader sits at the view's origin, heading up.
    discs = _series(contents, "/formation/robots/1/disc", "Points2D:positions")
    arrows = _series(contents, "/formation/robots/1/heading", "Arrows2D:vectors")
    for k in (0, 250, 500):
        assert np.allclose(discs[k][0], [0.0, 0.0], atol=1e-6)
        assert arrows[k][0][0] == pytest.approx(0.0, abs=1e-6) and arrows[k][0][1] > 0

    # The body triangle points along the heading.
    poses = pose_array(rec.messages, 1)
    bodies = _series(contents, "/map/robots/1/body", "LineStrips2D:strips")
    radius = scenario["robot"]["radius"]
    for k in (0, 250, 500):
        tip = np.array(bodies[k][0][0])
        heading = poses[k, :2] + 1.8 * radius * np.array([np.cos(poses[k, 2]), np.sin(poses[k, 2])])
        assert np.allclose(tip, heading, atol=1e-4)


def _blueprint_views(rrd: Path) -> dict[str, dict[str, Any]]:
    """view id -> {"class", "name", and its other blueprint components by name}."""
    reader = RrdReader(rrd)
    blueprints = reader.blueprints()
    assert len(blueprints) == 1
    views: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view":
            continue
        batch = chunk.to_record_batch()
        view = views.setdefault(parts[1], {})
        for name in batch.schema.names:
            if ":" in name:
                value = batch.column(name).to_pylist()[-1]
                view[name] = value[0] if isinstance(value, list) and len(value) == 1 else value
    return views


def test_rrd_carries_the_default_blueprint(converted: Path) -> None:
    """The map and the formation view are the two 2D views, side by side on top; every time
    series shows the whole run (data on both timelines unbounded, and so is its x axis)."""
    views = _blueprint_views(converted)
    names = {v["ViewBlueprint:display_name"] for v in views.values()}
    assert "Map" in names
    assert any("Fig. 5" in n for n in names) and any("Fig. 6" in n for n in names)
    assert any("Formation ρ" in n for n in names) and "Events" in names
    spatial = {v["ViewBlueprint:display_name"]: v for v in views.values()
               if v["ViewBlueprint:class_identifier"] == "2D"}
    assert set(spatial) == {"Map", FORMATION_TITLE}
    series = [v for v in views.values() if v["ViewBlueprint:class_identifier"] == "TimeSeries"]
    assert len(series) == 9  # Figs. 5-6, two formation errors, v, omega, observability, excitation, flow speed
    for view in series:
        ranges = {r["timeline"]: r["range"] for r in view["VisibleTimeRanges:ranges"]}
        assert ranges == {"sim_time": {"start": None, "end": None}, "tick": {"start": None, "end": None}}
        assert view["TimeAxis:view_range"] == {"start": None, "end": None}   # the x axis spans it all
    # the formation view opens on the formation: the leader and both slots of the held formation
    bounds = spatial[FORMATION_TITLE]["VisualBounds2D:range"]
    scenario = read_recording(GOLDEN).scenario
    here = np.zeros(2)
    for spec in scenario["formation"]["followers"]:
        lam = np.pi + spec["bearing"]
        here = here - spec["distance"] * np.array([np.cos(lam), np.sin(lam)])
        assert bounds["x_range"][0] < here[0] < bounds["x_range"][1]
        assert bounds["y_range"][0] < -here[1] < bounds["y_range"][1]   # the view's y points down
    # the map opens on the whole map: start, goal and obstacles
    bounds = spatial["Map"]["VisualBounds2D:range"]
    for x, y in [scenario["leader"]["start"][:2], scenario["leader"]["goal"]]:
        assert bounds["x_range"][0] < x < bounds["x_range"][1] and bounds["y_range"][0] < -y < bounds["y_range"][1]


def test_every_sample_is_drawn(converted: Path) -> None:
    """No series is aggregated when zoomed out (an average draws a chattering command as a
    flat line): every series style says Off, and every recorded command is a row."""
    contents = _contents(converted)
    styles = {e: v for (e, c, t), v in contents.items() if c == "SeriesLines:aggregation_policy" and t is None}
    series_entities = {e for (e, c, t) in contents if e.startswith("/series/") and c == "Scalars:scalars"}
    assert series_entities and series_entities <= set(styles)
    assert all(v == [1] or v == ["Off"] for v in styles.values()), set(map(str, styles.values()))   # 1 = Off
    rec = read_recording(GOLDEN)
    omega = _series(contents, "/series/3/cmd/omega", "Scalars:scalars")
    assert [omega[m["tick"]][0] for m in rec.messages[topics.cmd(3)]] == \
        pytest.approx([m["omega"] for m in rec.messages[topics.cmd(3)]])


def test_two_conversions_compare_equal(converted: Path, tmp_path: Path) -> None:
    from flowform_cli.view import save_rrd

    again = tmp_path / "again.rrd"
    counts = save_rrd(GOLDEN, again)
    assert counts["pose_samples"] == {1: 501, 2: 501, 3: 501}
    proc = _rerun("rrd", "compare", "--unordered", str(converted), str(again))
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-2000:]
    # ... and the comparison does tell recordings apart.
    other = tmp_path / "other.rrd"
    save_rrd(OTHER, other)
    assert _rerun("rrd", "compare", "--unordered", str(converted), str(other)).returncode != 0


def test_live_logging_gives_the_same_data_as_bulk(need_rerun: None, tmp_path: Path) -> None:
    """RerunLogger in live mode (row by row, as a bus bridge would) == convert's columns."""
    from flowform_rerun.bulk import convert

    out = {}
    for bulk in (True, False):
        path = tmp_path / f"bulk-{bulk}.rrd"
        stream = rr.RecordingStream("flowform", recording_id="test-view", send_properties=False)
        stream.set_log_time_enabled(False)
        stream.save(path)
        counts = convert(read_recording(GOLDEN), stream, bulk=bulk)
        stream.flush()
        stream.disconnect()
        assert counts["pose_samples"] == {1: 501, 2: 501, 3: 501}
        out[bulk] = (_contents(path), counts)
    (bulk_cells, bulk_counts), (live_cells, live_counts) = out[True], out[False]
    assert bulk_counts["entities"] == live_counts["entities"]
    assert bulk_counts["rows"] == live_counts["rows"]
    assert bulk_cells.keys() == live_cells.keys()
    differ = [k for k in bulk_cells if not _close(bulk_cells[k], live_cells[k])]
    assert not differ, differ[:5]


def test_truncated_recording_converts_what_it_holds(need_rerun: None, tmp_path: Path) -> None:
    from flowform_cli.view import save_rrd

    cut = tmp_path / "cut.mcap"
    data = GOLDEN.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    assert rec.truncated and 0 < rec.ticks < 501
    counts = save_rrd(cut, tmp_path / "cut.rrd")
    assert counts["truncated"]
    assert counts["pose_samples"] == {i: len(rec.messages[topics.pose(i)]) for i in (1, 2, 3)}
    assert _rerun("rrd", "verify", str(tmp_path / "cut.rrd")).returncode == 0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _pose_rows(rrd: Path, entity: str = "/map/robots/1/pose") -> int:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # a file still being written has no footer yet
            return sum(c.num_rows for c in _chunks(rrd) if c.entity_path == entity and not c.is_static)
    except Exception:
        return 0


def test_serve_streams_to_a_viewer_elsewhere(need_rerun: None, tmp_path: Path) -> None:
    """--serve prints its URL; a client (the rerun CLI saving what it receives, on loopback)
    gets every pose and the layout; Ctrl-C stops the server with exit 0."""
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "flowform_cli.main", "view", "recordings/paper-5s.mcap",
                               "--serve", "--port", str(port)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        assert line.rstrip().endswith(f"serving 501 ticks at rerun+http://127.0.0.1:{port}/proxy"), line
        out = tmp_path / "served.rrd"
        client = subprocess.Popen([str(RERUN_CLI), f"rerun+http://127.0.0.1:{port}/proxy", "--save", str(out),
                                   "--port", str(_free_port())], cwd=tmp_path,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline, rows = time.monotonic() + 60, 0
            while rows < 501 and time.monotonic() < deadline:
                time.sleep(0.5)
                rows = _pose_rows(out)
        finally:
            client.send_signal(signal.SIGINT)
            client.wait(timeout=30)
        assert rows == 501
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert len(RrdReader(out).blueprints()) == 1
    finally:
        server.send_signal(signal.SIGINT)
        _, err = server.communicate(timeout=30)
    assert server.returncode == 0, err


# -- without rerun-sdk -----------------------------------------------------------------------

HIDE_RERUN = textwrap.dedent("""
    import sys

    class HideRerun:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("rerun", "rerun_bindings", "rerun_sdk"):
                raise ImportError(f"No module named {name!r} (hidden by the test)")
            return None

    sys.meta_path.insert(0, HideRerun())
    from flowform_cli.main import main
    sys.exit(main(sys.argv[1:]))
""")


def test_view_without_rerun_says_how_to_install(tmp_path: Path) -> None:
    out = tmp_path / "never.rrd"
    proc = _flowform("view", "recordings/paper-5s.mcap", "--save", str(out), code=HIDE_RERUN)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [MISSING]
    assert proc.stdout == ""
    assert not out.exists()
    proc = _flowform("view", "recordings/paper-5s.mcap", "--serve", code=HIDE_RERUN)
    assert (proc.returncode, proc.stderr.splitlines()) == (2, [MISSING])


def test_view_help_has_examples() -> None:
    proc = _flowform("view", "--help")
    assert proc.returncode == 0
    assert "examples:" in proc.stdout and "--save FILE.rrd" in proc.stdout and "--serve" in proc.stdout
    assert proc.stderr == ""


def _static_rows(rrd: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for c in _chunks(rrd):
        if c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows


def _temporal_rows(rrd: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for c in _chunks(rrd):
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows


def test_screenshot_flags_are_checked(need_rerun: None, tmp_path: Path) -> None:
    """Bad --screenshot input: one line naming the flag, exit 2, no picture left behind."""
    out = tmp_path / "never.png"
    cases = {("--screenshot", str(out), "--time", "7"): "--time must be within the recording's 0..5 s, got 7",
             ("--screenshot", str(out), "--time", "-1"): "--time must be within",
             ("--screenshot", str(out), "--window-size", "big"): "--window-size must be WxH",
             ("--time", "2"): "--time and --window-size need --screenshot",
             ("--screenshot", str(out), "--port", "9000"): "--port needs a viewer or --serve",
             ("--screenshot", str(out), "--save", str(tmp_path / "x.rrd")): "not allowed with argument"}
    for args, message in cases.items():
        proc = _flowform("view", "recordings/paper-5s.mcap", *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr and proc.stderr.count("\n") == 1, (args, proc.stderr)
        assert not out.exists()


@pytest.mark.slow
def test_live_view_gives_the_entities_of_a_converted_recording(need_rerun: None, tmp_path: Path) -> None:
    """`flowform run --view-save` (the logger's live view, in windows of ticks) and `flowform
    view --save` of the run's recording hold the same entities: every static row once, the
    same temporal rows per entity, the same values (the info document of the converted file
    adds the report; the recording's name says where it came from)."""
    scenario = tmp_path / "short.json"
    data = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())
    data["duration"] = 2.0
    scenario.write_text(json.dumps(data))
    live, out, converted = tmp_path / "live.rrd", tmp_path / "live.mcap", tmp_path / "converted.rrd"
    run = _flowform("run", str(scenario), "--out", str(out), "--view-save", str(live), "--quiet")
    assert run.returncode == 1, run.stderr  # a 2 s run ends by time-out: "run failed", files complete
    assert _rerun("rrd", "verify", str(live)).returncode == 0
    assert _flowform("view", str(out), "--save", str(converted)).returncode == 0
    ticks = read_recording(out).ticks
    for i in (1, 2, 3):
        assert _pose_rows(live, f"/map/robots/{i}/pose") == ticks

    static_live, static_conv = _static_rows(live), _static_rows(converted)
    assert set(static_live) == set(static_conv)
    assert set(static_live.values()) == {1}, {e: n for e, n in static_live.items() if n != 1}
    assert set(static_conv.values()) == {1}
    assert {"/map/plan", "/map/robots/1/path", "/formation/estimate/2/ellipse", "/events"} <= \
        set(static_live) | set(_temporal_rows(live))
    assert _temporal_rows(live) == _temporal_rows(converted)

    live_cells, conv_cells = _contents(live), _contents(converted)
    assert live_cells.keys() == conv_cells.keys()
    # the recording's name says "(live)" or the file it came from
    differ = [k for k in live_cells if k[0] not in ("/info", "/__properties")
              and not _close(live_cells[k], conv_cells[k])]
    assert not differ, differ[:5]


@pytest.mark.slow
def test_stand_alone_viewer_bridge_streams_a_bus_run(need_rerun: None, tmp_path: Path) -> None:
    """flowform_services.viewer as its own process (for watching from another host): the world waits
    for it before tick 0, and it writes every pose of the run."""
    from flowform.scenario import load_scenario
    from flowform_cli.cosim import free_port, run_cosim, service_commands

    scenario_path = tmp_path / "short.json"
    data = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())
    data["duration"] = 1.0
    scenario_path.write_text(json.dumps(data))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out, live = tmp_path / "bridge.mcap", tmp_path / "bridge.rrd"
    cmds = service_commands(scenario_path, load_scenario(scenario_path), out, "bridge", endpoint, None, None,
                            False, 20.0)
    cmds["world"] += ["--wait-for", "viewer"]
    cmds["viewer"] = [sys.executable, "-m", "flowform_services.viewer", "--save", str(live), "--connect", endpoint,
                      "--run-id", "bridge"]
    result = run_cosim(cmds)
    assert result.ok, result.errors
    assert _rerun("rrd", "verify", str(live)).returncode == 0
    assert _pose_rows(live, "/map/robots/3/pose") == read_recording(out).ticks == 101
