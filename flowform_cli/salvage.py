"""A fault the logger could not record: the launcher writes it into the recording.

A logger killed or stopped cannot record its own end, and one killed in start-up leaves no
file at all.  ``flowform run`` knows the fault (it names the service and the tick) and the
scenario, so it makes the recording hold it:

- no file: a recording with the fault event at tick 0;
- a file without its end (truncated, or whole but with no end event): the readable ticks
  are copied into a new recording, followed by the fault event at the next tick; the file
  as the logger left it is kept beside it (``<name>.partial.mcap``), so nothing is lost.

A truncated file's last readable tick may be incomplete (a chunk may end inside it), so it
is left out of the copy; the copy is whole and passes ``flowform info``.  The copy keeps the
logger's ``environment`` metadata (protocol/environment.py); a new file, or a copy of one
without it, names this process's.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Any

from flowform_protocol.messages import Event
from flowform_protocol.recording import Recording, RecordingError, RecordingWriter, read_recording

#: The source named on a fault event the launcher wrote (the event schema's free-text source).
SOURCE = "launcher"


def partial_path(out: Path) -> Path:
    """Where the logger's own, unfinished file is kept."""
    return out.with_name(out.stem + ".partial" + out.suffix)


def record_fault(out: Path, scenario_dict: dict[str, Any], run_id: str, message: str) -> str:
    """Make ``out`` hold the fault ``message`` if it does not hold the run's end; returns a
    one-line description of what was done ("" if the recording already ends the run)."""
    recording: Recording | None = None
    if out.exists():
        try:
            recording = read_recording(out)
        except RecordingError:  # not readable at all (cut inside its header): keep it, start anew
            os.replace(out, partial_path(out))
            return _write(out, scenario_dict, run_id, message, {}, 0)
        if recording.end_event is not None:
            return ""
    by_tick: dict[int, list[tuple[str, dict[str, Any]]]] = defaultdict(list)
    if recording is not None:
        for topic, payloads in recording.messages.items():
            for payload in payloads:
                by_tick[payload["tick"]].append((topic, payload))
        if recording.truncated and by_tick:
            del by_tick[max(by_tick)]  # may be cut inside a chunk
        os.replace(out, partial_path(out))
        scenario_dict, run_id = recording.scenario, recording.run_id  # as the logger recorded them
    return _write(out, scenario_dict, run_id, message, by_tick, max(by_tick, default=-1) + 1,
                  (recording.environment or None) if recording is not None else None)


def _write(out: Path, scenario_dict: dict[str, Any], run_id: str, message: str,
           by_tick: dict[int, list[tuple[str, dict[str, Any]]]], fault_tick: int,
           environment: dict[str, str] | None = None) -> str:
    writer = RecordingWriter(out, scenario_dict, run_id, environment)
    try:
        for tick in sorted(by_tick):
            writer.write_tick(tick, by_tick[tick])
        tc = scenario_dict["tc"]
        writer.write_tick(fault_tick, [Event(run_id, fault_tick, fault_tick * tc, "error", "fault", SOURCE,
                                             message[:500]).record()])
    finally:
        writer.close()
    kept = f"; the logger's own file is {partial_path(out)}" if partial_path(out).exists() else ""
    return f"the fault is recorded at tick {fault_tick} of {out} ({len(by_tick)} ticks before it{kept})"

