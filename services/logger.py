"""Logger service: subscribes to every topic of the run and writes the MCAP recording.

    python -m services.logger --out FILE.mcap [--connect tcp/127.0.0.1:7447] [--run-id ID]

Samples arrive in any order; they are buffered by tick and each tick is written, in the
canonical order, once it is complete: all of its fixed messages (clock, poses, bearings,
commands, estimates, and the plan at tick 0) are in and the world has moved on (the clock of
tick k+1) or ended the run at k.  The bytes written are the bytes received, so the recording
equals the in-process one.  Chunks are flushed every second of sim time (RecordingWriter); on
a fault or an interruption whatever is buffered is written and the file closed, so it stays
readable.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

from flowform_cli.args import OneLineParser
from protocol import codec, topics
from protocol.codec import MessageError
from protocol.recording import RecordingWriter
from services.agent_loop import Stop, next_message
from services.bus import Bus, Inbound, ServiceError, add_bus_arguments, fetch_scenario, run_client

if TYPE_CHECKING:
    from services.viewer import LiveView

SERVICE = "logger"
END_KINDS = {"arrived", "collision", "timeout", "stagnation", "fault"}


class TickAssembler:
    def __init__(self, writer: RecordingWriter, n_robots: int, view: LiveView | None = None) -> None:
        self.writer = writer
        self.view = view
        self.n = n_robots
        self.buffers: dict[int, list[tuple[str, bytes]]] = defaultdict(list)
        self.fixed: dict[int, int] = defaultdict(int)
        self.clocks: set[int] = set()
        self.next_tick = 0
        self.end_tick: int | None = None
        self.faulted = False

    def expected(self, tick: int) -> int:
        return 4 * self.n - 1 + (1 if tick == 0 else 0)

    def add(self, topic: str, data: bytes) -> None:
        try:
            kind = topics.kind_of(topic)
            payload = codec.check(kind, codec.decode(data))
        except (ValueError, MessageError) as exc:
            raise ServiceError(f"logger: bad message on {topic}: {exc}") from None
        tick = payload["tick"]
        if tick < self.next_tick:
            raise ServiceError(f"logger: message on {topic} for tick {tick} arrived after that tick was written")
        self.buffers[tick].append((topic, data))
        if kind == "event":
            if payload["kind"] in END_KINDS:
                self.end_tick = tick
                self.faulted = payload["kind"] == "fault"
        else:
            self.fixed[tick] += 1
            if kind == "clock":
                self.clocks.add(tick)
        self._write_complete()

    def _complete(self, tick: int) -> bool:
        return self.fixed[tick] == self.expected(tick) and (tick + 1 in self.clocks or self.end_tick == tick)

    def _write_complete(self) -> None:
        while self._complete(self.next_tick):
            self._write(self.next_tick)

    def _write(self, tick: int) -> None:
        messages = self.buffers.pop(tick, [])
        self.writer.write_encoded(tick, messages)
        if self.view is not None:
            self.view.tick(tick, [(topic, codec.decode(data)) for topic, data in messages])
        self.fixed.pop(tick, None)
        self.next_tick = tick + 1

    @property
    def done(self) -> bool:
        return self.end_tick is not None and (self.faulted or self.next_tick > self.end_tick)

    def flush_partial(self) -> None:
        """Write every buffered tick, complete or not (a fault or an interruption)."""
        for tick in sorted(t for t in self.buffers if t >= self.next_tick):
            self._write(tick)


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m services.logger", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("FLOWFORM_OUT", "out/run.mcap")),
                        help="recording to write (env FLOWFORM_OUT; a folder means <folder>/<run_id>.mcap)")
    parser.add_argument("--view", metavar="spawn|FILE.rrd",
                        help="also stream every written tick to Rerun: a spawned viewer, or an .rrd file")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    # No lower CPU priority for the logger: with BLOCK congestion control a subscriber that
    # falls behind makes its publishers wait, so a starved logger would stall the run.
    return run_client(SERVICE, args, lambda bus: record(bus, args))


def record(bus: Bus, args: argparse.Namespace) -> int:
    """Write the run to ``args.out``; whatever happens, the file is closed and readable."""
    bus.watch_liveliness()
    scenario = fetch_scenario(bus, args.startup_timeout)
    out = args.out / f"{args.run_id}.mcap" if args.out.is_dir() else args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    view = None
    if args.view:
        from services.viewer import LiveView

        view = LiveView(scenario, args.run_id, args.view)
    writer = RecordingWriter(out, scenario, args.run_id)
    assembler = TickAssembler(writer, writer.n, view)
    try:
        bus.subscribe("/**")
        bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
        bus.declare_alive()
        while not assembler.done:
            wait = args.startup_timeout if assembler.next_tick == 0 else args.tick_timeout
            item = next_message(bus, wait, assembler.next_tick - 1)
            if isinstance(item, Inbound) and not item.topic.startswith("/control"):
                assembler.add(item.topic, item.data)
        if assembler.faulted:
            assembler.flush_partial()
        writer.close()
        bus.control("logged", {"tick": assembler.end_tick})
        try:  # wait for the world's shutdown so it can see the confirmation
            while True:
                next_message(bus, args.tick_timeout, assembler.end_tick)
        except Stop:
            pass
        return 1 if assembler.faulted else 0
    except Stop:
        return 1
    finally:
        if not writer.closed:
            assembler.flush_partial()
            writer.close()
        if view is not None:
            view.close()


if __name__ == "__main__":
    sys.exit(main())
