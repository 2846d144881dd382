"""``flowform migrate``: a recording of the layout before 0.3.0 written in today's, and the
ways it refuses, each in one line."""

from __future__ import annotations

import subprocess
import sys

from conftest import ROOT

from flowform_protocol.recording import read_raw, read_recording

LEGACY = ROOT / "recordings" / "legacy" / "paper-5s-v0.2.0.mcap"


def _migrate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flowform_cli.main", "migrate", *args], capture_output=True,
                          text=True, timeout=120)


def test_migrate_writes_todays_layout_and_says_what_it_did(tmp_path):
    new = tmp_path / "new.mcap"
    done = _migrate(str(LEGACY), str(new))
    assert done.returncode == 0 and not done.stderr, done.stderr
    assert done.stdout.startswith(f"{new}: 501 ticks, ") and "flowform.columns" in done.stdout
    assert set(read_raw(new).encodings.values()) == {"json", "protobuf"}
    assert read_recording(new).complete
    # the legacy file still reads and reports as before, and info names its layout
    info = subprocess.run([sys.executable, "-m", "flowform_cli.main", "info", str(LEGACY)], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0 and "layout: flowform.columns (before 0.3.0" in info.stdout
    replay = subprocess.run([sys.executable, "-m", "flowform_cli.main", "replay", str(LEGACY), "--check"],
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0 and "matches the recording bit for bit" in replay.stdout, replay.stderr


def test_migrate_refuses_in_one_line(tmp_path):
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep")
    for args, cause in (([str(LEGACY), str(taken)], "exists: give --force"),
                        ([str(LEGACY), str(LEGACY)], "is the recording to migrate"),
                        ([str(taken), str(tmp_path / "out.mcap")], "not an MCAP recording")):
        done = _migrate(*args)
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1 and cause in done.stderr, \
            done.stderr
    assert taken.read_bytes() == b"keep" and not (tmp_path / "out.mcap").exists()
