"""Logger service: records the run's /world/log stream to an MCAP file.

    python -m flowform_services.logger --out FILE.mcap [--connect tcp/127.0.0.1:7447] [--run-id ID]

Each /world/log frame is one whole tick: every message of it (clock, poses, bearings, the
robots' commands and estimates, plan, events), the per-robot kinds as packed records
(protocol/frames.py).  It is written as received, a kind that came in parts (the leader's
command and each group's) as the one packed message of all of them, so the recording equals
the in-process one byte for byte.  Chunks are flushed every second of sim time
(RecordingWriter); on a fault or an interruption the file is closed, so it stays readable up
to the last tick received.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from flowform_protocol import codec, frames, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import Event
from flowform_protocol.recording import RecordingWriter
from flowform_services.agent_loop import Stop, next_message
from flowform_services.args import OneLineParser, fail
from flowform_services.bus import Bus, Inbound, ServiceError, add_bus_arguments, fetch_scenario, run_client, world_wait
from flowform_services.foxglove_live import is_loopback, parse_address
from flowform_services.rejects import Rejects, conflict
from flowform_services.security import certs_from

if TYPE_CHECKING:
    from flowform_services.viewer import LiveView

SERVICE = "logger"
LOG_BACKLOG = 50  # frames (ticks) received and not yet written
#: s of silence on world/log, after the tick a shutdown names, before it is taken as the world's
SHUTDOWN_QUIET = 1.0


class LogStream:
    """Writes each frame of /world/log, one whole tick, to the recording (in canonical order).

    A frame that cannot be the world's (it does not decode or match its schemas, is of another
    run or of a tick other than the next, or is a copy of the last one) is refused
    (services/rejects.py); a different well-formed frame for the tick just written is a fault."""

    def __init__(self, writer: RecordingWriter, view: LiveView | None = None, run_id: str | None = None,
                 tc: float = 0.0) -> None:
        self.writer = writer
        self.view = view
        self.run_id = run_id
        self.tc = tc
        self.next_tick = 0
        self.end_tick: int | None = None
        self.faulted = False
        self.rejects = Rejects(SERVICE)
        self.last_frame = b""

    def add(self, frame: bytes) -> None:
        tick = self.next_tick
        try:
            checked = frames.decode_checked(frame)
        except MessageError as exc:
            return self.rejects.add(topics.WORLD_LOG, str(exc), tick)
        why = self.writer.refusal(checked)  # before the ticks: a frame it cannot write is no conflict
        if why is not None:
            return self.rejects.add(topics.WORLD_LOG, why, tick)
        heads = [frames.header(payload) for _, _, payload in checked]
        ticks = {head["tick"] for head in heads}
        if len(ticks) != 1 or (self.run_id is not None and any(h["run_id"] != self.run_id for h in heads)):
            return self.rejects.add(topics.WORLD_LOG, f"messages of ticks {sorted(ticks)[:4]} or of another run "
                                    "in one frame", tick)
        got = ticks.pop()
        if got == tick - 1:
            if frame == self.last_frame:
                return self.rejects.add(topics.WORLD_LOG, f"a copy of the frame of tick {got}", tick)
            raise ServiceError(conflict(SERVICE, topics.WORLD_LOG, got))
        if got != tick:
            return self.rejects.add(topics.WORLD_LOG, f"a frame of tick {got}, expected tick {tick}", tick)
        try:  # a message of a channel the run does not have, or parts that do not fit: refused
            self.writer.write_encoded(tick, checked)
        except ValueError as exc:
            return self.rejects.add(topics.WORLD_LOG, str(exc), tick)
        for topic, _, payload in checked:  # the end only of a frame written
            if topic == topics.EVENTS and payload["kind"] in topics.END_KINDS:
                self.end_tick = tick
                self.faulted = payload["kind"] == "fault"
        if self.view is not None:
            self.view.tick(tick, frames.messages_of(checked))
        self.next_tick = tick + 1
        self.last_frame = frame
        return None

    def write_fault(self, message: str) -> None:
        """The logger's own record of a fault the world cannot write (it died, stalled, or two
        frames conflict): a frame of the next tick holding the fault event."""
        if self.done or self.run_id is None:
            return
        k = self.next_tick
        topic, payload = Event(self.run_id, k, k * self.tc, "error", "fault", SERVICE, message[:500]).record()
        self.writer.write_encoded(k, [(topic, codec.encode(payload), payload)])
        self.end_tick, self.faulted = k, True

    @property
    def done(self) -> bool:
        return self.end_tick is not None


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.logger", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("FLOWFORM_OUT", "out/run.mcap")),
                        help="recording to write (env FLOWFORM_OUT; a folder means <folder>/<run_id>.mcap)")
    parser.add_argument("--view", metavar="spawn|FILE.rrd",
                        help="also stream every written tick to Rerun: a spawned viewer, or an .rrd file")
    parser.add_argument("--foxglove", metavar="[HOST:]PORT", default=os.environ.get("FLOWFORM_FOXGLOVE") or None,
                        help="also serve the recording live over the Foxglove WebSocket protocol (env "
                             "FLOWFORM_FOXGLOVE; HOST defaults to 127.0.0.1; services/foxglove_live.py)")
    parser.add_argument("--force", action="store_true", default=os.environ.get("FLOWFORM_FORCE", "") not in ("", "0"),
                        help="overwrite an existing recording (env FLOWFORM_FORCE=1); without it one is refused")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    out = _out_path(args)
    if out.exists() and not args.force:  # refused before the bus opens: a recording is never lost
        return fail(f"logger: {out} exists: give --force (FLOWFORM_FORCE=1) to overwrite it, or another --run-id",
                    code=2)
    if args.foxglove:
        try:
            host, _ = parse_address(args.foxglove)
        except ServiceError as exc:
            return fail(f"logger: {exc}", code=2)
        if args.certs and not is_loopback(host):
            return fail(f"logger: --foxglove {args.foxglove}: under --certs the Foxglove server listens on loopback "
                        "only (its clients cannot be authenticated: foxglove-sdk asks them for no certificate)", code=2)
    # No lower CPU priority for the logger: with BLOCK congestion control a subscriber that
    # falls behind makes its publishers wait, so a starved logger would stall the run.
    return run_client(SERVICE, args, lambda bus: record(bus, args))


def _before_the_end(bus: Bus, log: LogStream, stop: Stop, wait: float) -> str:
    """A shutdown before the run's end event: the world's (after a fault) or a forgery, which an
    unauthenticated bus cannot tell by its content.  The world sends it after its last world/log
    frame, on another key, so it may overtake frames: they are taken up to the tick it names.
    After that tick the world's is followed by silence (or the world leaving): "stop", or "end"
    if the end event came meanwhile; a frame past that tick shows it forged: refused, counted,
    and the run goes on ("forged")."""
    tick = json.loads(stop.args[0])["tick"]
    deadline = time.monotonic() + wait
    while not log.done and (left := deadline - time.monotonic()) > 0:
        try:
            item = bus.inbox.get(timeout=min(left, wait if log.next_tick <= tick else SHUTDOWN_QUIET))
        except queue.Empty:
            return "stop"
        if not isinstance(item, Inbound):
            if item == ("gone", "world"):
                return "stop"
            continue  # another shutdown, a token: the frames decide
        before = log.next_tick
        log.add(item.data)
        if before > tick and log.next_tick > before:  # a frame of a tick after the one it named
            log.rejects.add("/control/shutdown", f"the world's frames went on after its tick {tick}", tick)
            return "forged"
    return "end" if log.done else "stop"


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
    live = None
    if args.foxglove:
        from flowform_services.foxglove_live import FoxgloveLive

        live = FoxgloveLive(args.foxglove, f"flowform {args.run_id}", certs_from(args.certs))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        writer = RecordingWriter(out, scenario, args.run_id, live=live)
    except OSError as exc:  # named, before tick 0: the world reports the logger's exit
        if live is not None:
            live.close()
        raise ServiceError(f"logger: cannot write {out}: {exc.strerror or exc}") from None
    view = None
    log = LogStream(writer, None, args.run_id, scenario["tc"])
    wait = world_wait(args.tick_timeout)  # the world's verdict on a stalled robot comes first
    try:
        if args.view:
            from flowform_services.viewer import LiveView

            log.view = view = LiveView(scenario, args.run_id, args.view)
        bus.subscribe(topics.WORLD_LOG)
        bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
        bus.declare_alive()
        shut = False
        while not log.done:
            try:
                log.add(next_message(bus, args.startup_timeout + wait if log.next_tick == 0 else wait,
                                     log.next_tick - 1, log.rejects).data)
            except Stop as stop:
                verdict = _before_the_end(bus, log, stop, wait)
                if verdict == "stop":
                    log.rejects.report()
                    return 1
                shut = verdict == "end"
        writer.close()
        bus.control("logged", {"tick": log.end_tick})
        try:  # wait for the world's shutdown so it can see the confirmation
            while not shut:
                next_message(bus, wait, log.end_tick, log.rejects)
        except Stop:
            pass
        log.rejects.report()
        return 1 if log.faulted else 0
    except Stop:
        log.rejects.report()
        return 1
    except ServiceError as exc:  # the world died or stalled, or two frames conflict: recorded here
        log.write_fault(str(exc))
        raise
    except KeyboardInterrupt:
        log.write_fault(f"logger: interrupted at tick {log.next_tick}")
        raise
    finally:
        writer.close()
        if view is not None:
            view.close()
        if live is not None:
            live.close()


if __name__ == "__main__":
    sys.exit(main())
