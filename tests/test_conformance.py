"""Recordings read by readers no one here wrote, on a fresh run, on the goldens and on a migrated
recording of the older layout:

* @mcap/core's McapIndexedReader (npm), what Foxglove and Lichtblick open files with, decoding
  every message with its channel's own schema: ajv for JSON Schema, protobufjs for protobuf
  (tests/conformance/read_mcap.mjs);
* the ``mcap`` Python reader by its indexes, decoding with ``mcap-protobuf-support``;
* Rerun's own MCAP import (``rerun mcap convert``), which must turn every robot's pose into
  decoded fields, not raw bytes.

None of these may skip in CI: a missing tool fails the build."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from mcap.decoder import DecoderFactory as BaseDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from flowform_protocol import scene, topics
from flowform_protocol.recording import read_raw, read_recording

HERE = ROOT / "tests" / "conformance"
GOLDEN = sorted((ROOT / "recordings").glob("*.mcap"))
LEGACY = ROOT / "recordings" / "legacy" / "paper-5s-v0.2.0.mcap"


def _tool_missing(what: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"{what} is needed for the conformance tests")
    pytest.skip(f"{what} is not installed")


@pytest.fixture(scope="module")
def node_reader() -> Path:
    """The reader script, its npm packages installed (npm ci) if they are not yet."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        _tool_missing("node and npm")
    if not (HERE / "node_modules" / "protobufjs").is_dir():
        subprocess.run(["npm", "ci", "--silent", "--no-audit", "--no-fund"], cwd=HERE, check=True, timeout=300)
    return HERE / "read_mcap.mjs"


def read_with_node(script: Path, path: Path) -> dict:
    done = subprocess.run(["node", str(script), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    """The goldens, a fresh run (moving obstacles: their frames too) and the legacy golden migrated."""
    folder = tmp_path_factory.mktemp("conformance")
    fresh = folder / "crossing.mcap"
    done = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(ROOT / "scenarios" / "crossing.yaml"),
                           "--bus", "none", "--duration", "1", "--out", str(fresh), "--quiet"],
                          capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr  # 1: ended by time-out
    migrated = folder / "migrated.mcap"
    done = subprocess.run([sys.executable, "-m", "flowform_cli.main", "migrate", str(LEGACY), str(migrated)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return {**{p.name: p for p in GOLDEN}, "fresh": fresh, "migrated": migrated}


CASES = [*(p.name for p in GOLDEN), "fresh", "migrated"]


@pytest.mark.parametrize("which", CASES)
def test_the_indexed_reader_decodes_every_message_with_its_channels_schema(node_reader, recordings, which):
    path = recordings[which]
    got = read_with_node(node_reader, path)
    raw = read_raw(path)
    ours = {topic: len(messages) for topic, messages in raw.raw.items() if messages}
    assert got["invalid"] == []
    assert got["decoded"] == got["messages"] == sum(got["topics"].values()) > 0  # every message, 100 %
    assert set(got["by_encoding"]) == {"json", "protobuf"}
    assert {t: c for t, c in got["topics"].items() if t not in scene.SCENE_TOPICS} == ours
    assert set(scene.SCENE_TOPICS) <= set(got["topics"])
    rec = read_recording(path)
    first = got["first"][topics.POSES]  # what a plot panel sees: one array per field
    assert first["robot"] == list(range(1, rec.n_robots + 1)) and first["tick"] == 0
    assert first["x"] == [rec.messages[topics.pose(i)][0]["x"] for i in range(1, rec.n_robots + 1)]
    cmd = got["first"][topics.COMMANDS]
    assert cmd["status"][0] == rec.messages[topics.cmd(1)][0]["status"]
    assert cmd["v"] == [rec.messages[topics.cmd(i)][0]["v"] for i in range(1, rec.n_robots + 1)]
    assert got["schemas"]["/scene/map"] == "foxglove.SceneUpdate"


class _JsonDecoderFactory(BaseDecoderFactory):
    """The mcap package decodes no JSON itself: json.loads for channels of encoding json."""

    def decoder_for(self, message_encoding, schema):
        return (lambda data: json.loads(data)) if message_encoding == "json" else None


@pytest.mark.parametrize("which", ["paper-5s.mcap", "fresh"])
def test_the_mcap_python_reader_finds_by_the_indexes_and_decodes_every_message(recordings, which):
    path = recordings[which]
    rec = read_recording(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), _JsonDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert all(index.message_index_offsets for index in summary.chunk_indexes)  # the per-message indexes
        counts: dict[str, int] = {}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == topics.POSES and message.sequence == 7:
                robots = list(decoded.robot)
                assert robots == list(range(1, rec.n_robots + 1))
                assert list(decoded.theta) == [rec.messages[topics.pose(i)][7]["theta"] for i in robots]
        assert counts[topics.POSES] == rec.ticks
        # a time range read through the message indexes: exactly the ticks inside it
        tick_ns = round(rec.scenario["tc"] * 1e9)
        window = list(reader.iter_messages(topics=[topics.POSES], starting_at=20 * tick_ns, ending_before=30 * tick_ns))
        assert [m.sequence for _, _, m in window] == list(range(20, 30))
    assert sum(counts.values()) == summary.statistics.message_count


def _rerun() -> str:
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(exe).exists():
        _tool_missing("the rerun CLI (rerun-sdk)")
    return exe


@pytest.mark.parametrize("which", ["paper-5s.mcap", "fresh"])
def test_rerun_s_own_import_decodes_every_robots_pose_into_fields(recordings, which, tmp_path):
    rerun, path = _rerun(), recordings[which]
    out = tmp_path / "converted.rrd"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    done = subprocess.run([rerun, "mcap", "convert", str(path), "-o", str(out)], capture_output=True, text=True,
                          timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    printed = subprocess.run([rerun, "rrd", "print", str(out)], capture_output=True, text=True, timeout=120, env=env)
    assert printed.returncode == 0, printed.stderr
    rows: dict[tuple[str, str], int] = {}
    for count, entity, columns in re.findall(r"with (\d+) rows .*? - (\S+) - data columns: \[(.*?)\]",
                                             printed.stdout):
        for column in columns.split():
            key = (entity.replace("\\", ""), column)
            rows[key] = rows.get(key, 0) + int(count)
    rec = read_recording(path)
    every = round(scene.PERIOD / rec.scenario["tc"])
    scene_ticks = len(range(0, rec.ticks, every))
    # the packed kinds as decoded structs (fields, not bytes), one row a tick
    for topic, message in ((topics.POSES, "flowform.Poses"), (topics.COMMANDS, "flowform.Commands"),
                           (topics.BEARINGS, "flowform.Bearings"), (topics.ESTIMATES, "flowform.Estimates")):
        assert rows.get((topic, f"{message}:message")) == rec.ticks, sorted(rows)
        assert (topic, "McapMessage:data") not in rows
    # the robots as Rerun's own archetypes: poses, points it draws, transforms
    assert rows[("/scene/robots", "InstancePoses3D:translations")] == scene_ticks
    assert rows[("/scene/robot_points", "Points3D:positions")] == scene_ticks
    assert rows[("/tf", "Transform3D:translation")] >= scene_ticks * rec.n_robots
    assert rows[("/scene/map_points", "Points3D:positions")] == 1


def test_the_migrated_legacy_recording_holds_the_legacy_messages(recordings):
    old, new = read_recording(LEGACY), read_recording(recordings["migrated"])
    assert set(old.encodings.values()) == {"json", "flowform.columns"}
    assert set(new.encodings.values()) == {"json", "protobuf"}
    assert dict(old.messages) == dict(new.messages) and old.environment == new.environment
    # written today, the same run gives the same file: only the writer's version differs
    golden = read_recording(ROOT / "recordings" / "paper-5s.mcap")
    assert dict(golden.messages) == dict(new.messages)
    assert np.isfinite([m["x"] for m in new.messages[topics.pose(2)]]).all()
