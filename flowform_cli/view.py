"""``flowform view``: a recording in the Rerun viewer (flowform_rerun), with the run's report
in the viewer's ``info`` document."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flowform_cli.report import report_text
from flowform_protocol.recording import read_recording
from flowform_rerun import session


def save_rrd(recording_path: Path, rrd_path: Path) -> dict[str, Any]:
    """``flowform view --save``: the recording and its layout in an .rrd file; the counts of
    :func:`flowform_rerun.session.save_rrd`."""
    recording = read_recording(recording_path)
    return session.save_rrd(recording, rrd_path, report=report_text(recording))


def open_viewer(recording_path: Path, serve: bool = False, port: int | None = None) -> None:
    """``flowform view [--serve]``: spawn a local viewer, or serve for one elsewhere."""
    recording = read_recording(recording_path)
    session.open_viewer(recording, serve=serve, port=port, report=report_text(recording))


def screenshot(recording_path: Path, png_path: Path, at: float | None = None,
               size: tuple[int, int] = session.SCREENSHOT_SIZE) -> dict[str, Any]:
    """``flowform view --screenshot``: the viewer with the default layout rendered to a PNG."""
    recording = read_recording(recording_path)
    return session.screenshot(recording, png_path, at=at, size=size, report=report_text(recording))
