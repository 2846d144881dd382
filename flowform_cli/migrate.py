"""``flowform migrate OLD NEW``: a recording of an older layout written again in today's.

Recordings made before 0.3.0 store the per-robot kinds as ``flowform.columns`` messages, which
no reader but flowform's decodes, and have no scene (protocol/scene.py).  flowform still reads
them (``info``, ``report``, ``replay``, ``view``); ``migrate`` rewrites one with today's writer,
so that Foxglove, Lichtblick, Rerun's MCAP import and any protobuf reader open it.  Every message
is carried over as it was (the JSON ones byte for byte); the new file is read back and its
messages compared with the old one's before the command reports success.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from flowform_cli.errors import EXIT_BAD_INPUT, EXIT_OK
from flowform_protocol.recording import RecordingError, RecordingWriter, read_recording


def migrate(old: Path, new: Path, force: bool = False) -> int:
    """Write ``old`` to ``new`` in today's layout; one line on stdout, or one on stderr."""
    import sys

    if new.resolve() == old.resolve():
        print(f"flowform migrate: {new}: is the recording to migrate; give another path", file=sys.stderr)
        return EXIT_BAD_INPUT
    if new.exists() and not force:
        print(f"flowform migrate: {new} exists: give --force to overwrite it", file=sys.stderr)
        return EXIT_BAD_INPUT
    rec = read_recording(old)
    by_tick: dict[int, list[tuple[str, dict[str, Any]]]] = defaultdict(list)
    for topic, messages in rec.messages.items():
        for message in messages:
            by_tick[message["tick"]].append((topic, message))
    writer = RecordingWriter(new, rec.scenario, rec.run_id, environment=dict(rec.environment))
    try:
        for tick in sorted(by_tick):
            writer.write_tick(tick, by_tick[tick])
    finally:
        writer.close()
    back = read_recording(new)
    if dict(back.messages) != dict(rec.messages):
        raise RecordingError(f"{new}: the migrated messages differ from {old}'s (not written as read)")
    before = sorted(set(rec.encodings.values()))
    state = "complete" if rec.complete else f"incomplete as the original: {rec.incomplete_reason}"
    print(f"{new}: {rec.ticks} ticks, {sum(rec.counts().values())} messages from {old} "
          f"({', '.join(before) or 'json'} -> json, protobuf and the Foxglove scene); {state}")
    return EXIT_OK
