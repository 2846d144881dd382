"""Logger service: records the run's /world/log stream to an MCAP file.

    python -m flowform_services.logger --out FILE.mcap [--connect tcp/127.0.0.1:7447] [--run-id ID]

Each /world/log frame is one whole tick: every message of it (clock, poses, bearings, the
robots' commands and estimates as they sent them, plan, events), in canonical order, written
as received, so the recording equals the in-process one byte for byte.  Chunks are flushed
every second of sim time (RecordingWriter); on a fault or an interruption the file is closed,
so it stays readable up to the last tick received.
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from flowform_protocol import frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.recording import RecordingWriter
from flowform_services.agent_loop import Stop, next_message
from flowform_services.args import OneLineParser, fail
from flowform_services.bus import Bus, ServiceError, add_bus_arguments, fetch_scenario, run_client

if TYPE_CHECKING:
    from flowform_services.viewer import LiveView

SERVICE = "logger"
LOG_BACKLOG = 50  # frames (ticks) received and not yet written


class LogStream:
    """Writes each frame of /world/log, one whole tick in canonical order, to the recording."""

    def __init__(self, writer: RecordingWriter, view: LiveView | None = None) -> None:
        self.writer = writer
        self.view = view
        self.next_tick = 0
        self.end_tick: int | None = None
        self.faulted = False

    def add(self, frame: bytes) -> None:
        try:
            checked = frames.decode_checked(frame)
        except MessageError as exc:
            raise ServiceError(f"logger: bad message on {topics.WORLD_LOG}: {exc}") from None
        tick = self.next_tick
        for topic, _, payload in checked:
            if payload["tick"] != tick:
                raise ServiceError(f"logger: {topic} of tick {payload['tick']} in the frame of tick {tick} "
                                   f"on {topics.WORLD_LOG}")
            if topic == topics.EVENTS and payload["kind"] in topics.END_KINDS:
                self.end_tick = tick
                self.faulted = payload["kind"] == "fault"
        self.writer.write_encoded(tick, checked)
        if self.view is not None:
            self.view.tick(tick, [(topic, payload) for topic, _, payload in checked])
        self.next_tick = tick + 1

    @property
    def done(self) -> bool:
        return self.end_tick is not None


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.logger", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("FLOWFORM_OUT", "out/run.mcap")),
                        help="recording to write (env FLOWFORM_OUT; a folder means <folder>/<run_id>.mcap)")
    parser.add_argument("--view", metavar="spawn|FILE.rrd",
                        help="also stream every written tick to Rerun: a spawned viewer, or an .rrd file")
    parser.add_argument("--force", action="store_true", default=os.environ.get("FLOWFORM_FORCE", "") not in ("", "0"),
                        help="overwrite an existing recording (env FLOWFORM_FORCE=1); without it one is refused")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    out = _out_path(args)
    if out.exists() and not args.force:  # refused before the bus opens: a recording is never lost
        return fail(f"logger: {out} exists: give --force (FLOWFORM_FORCE=1) to overwrite it, or another --run-id",
                    code=2)
    # No lower CPU priority for the logger: with BLOCK congestion control a subscriber that
    # falls behind makes its publishers wait, so a starved logger would stall the run.
    return run_client(SERVICE, args, lambda bus: record(bus, args))


def _out_path(args: argparse.Namespace) -> Path:
    return args.out / f"{args.run_id}.mcap" if args.out.is_dir() else args.out


def record(bus: Bus, args: argparse.Namespace) -> int:
    """Write the run to ``args.out``; whatever happens, the file is closed and readable."""
    # A bounded inbox: a logger that falls behind blocks its Zenoh callback, and the reliable,
    # blocking /world/log makes the world wait, instead of frames piling up here (memory
    # stays flat however long the run).
    bus.inbox = queue.Queue(maxsize=LOG_BACKLOG)
    bus.watch_liveliness()
    scenario = fetch_scenario(bus, args.startup_timeout)
    out = _out_path(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    view = None
    if args.view:
        from flowform_services.viewer import LiveView

        view = LiveView(scenario, args.run_id, args.view)
    writer = RecordingWriter(out, scenario, args.run_id)
    log = LogStream(writer, view)
    try:
        bus.subscribe(topics.WORLD_LOG)
        bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
        bus.declare_alive()
        while not log.done:
            wait = args.startup_timeout if log.next_tick == 0 else args.tick_timeout
            log.add(next_message(bus, wait, log.next_tick - 1).data)
        writer.close()
        bus.control("logged", {"tick": log.end_tick})
        try:  # wait for the world's shutdown so it can see the confirmation
            while True:
                next_message(bus, args.tick_timeout, log.end_tick)
        except Stop:
            pass
        return 1 if log.faulted else 0
    except Stop:
        return 1
    finally:
        writer.close()
        if view is not None:
            view.close()


if __name__ == "__main__":
    sys.exit(main())
