"""Recordings read by a reader no one here wrote: @mcap/core's McapIndexedReader (npm), what
Foxglove and Lichtblick open files with, and ajv for the JSON channels (tests/conformance/).

Today it proves the file opens by its indexes, every message is found, and every JSON message
decodes and validates against its channel's own JSON Schema; the per-robot kinds are still
``flowform.columns``, which it counts and cannot decode."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from flowform_protocol.recording import COLUMNS_ENCODING, read_raw

HERE = ROOT / "tests" / "conformance"
GOLDEN = sorted((ROOT / "recordings").glob("*.mcap"))


@pytest.fixture(scope="module")
def node_reader() -> Path:
    """The reader script, its npm packages installed (npm ci) if they are not yet."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("node and npm are needed for the conformance tests")
        pytest.skip("node and npm are not installed")
    if not (HERE / "node_modules" / "@mcap" / "core").is_dir():
        subprocess.run(["npm", "ci", "--silent", "--no-audit", "--no-fund"], cwd=HERE, check=True, timeout=300)
    return HERE / "read_mcap.mjs"


def read_with_node(script: Path, path: Path) -> dict:
    done = subprocess.run(["node", str(script), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("conformance") / "walls.mcap"
    done = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(ROOT / "scenarios" / "walls.yaml"),
                           "--bus", "none", "--duration", "1", "--out", str(out), "--quiet"],
                          capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr  # 1: ended by time-out
    return out


@pytest.mark.parametrize("which", [*(p.name for p in GOLDEN), "fresh"])
def test_the_indexed_reader_finds_every_message_and_decodes_every_json_one(node_reader, fresh, which):
    path = fresh if which == "fresh" else ROOT / "recordings" / which
    got = read_with_node(node_reader, path)
    ours = {topic: len(messages) for topic, messages in read_raw(path).raw.items() if messages}
    assert got["messages"] == sum(got["topics"].values()) > 0
    assert got["topics"] == ours  # the same messages on the same channels as flowform's own reader
    assert got["invalid"] == []
    json_count = got["by_encoding"].get("json", 0)
    assert got["decoded"] == json_count > 0
    # what is left is the columns channels, and nothing else
    assert set(got["by_encoding"]) <= {"json", COLUMNS_ENCODING}
