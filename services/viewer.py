"""Live view of a running co-simulation in Rerun.

    python -m flowform_services.viewer [--save FILE.rrd] [--connect ...] [--run-id ID]

:class:`LiveView` logs complete ticks with the same entities and layout as ``flowform view``
(flowform_rerun), to a spawned viewer or into an .rrd file as it goes.  ``flowform run
--view`` hands it to the logger, which receives every message anyway; this module's ``main``
is a stand-alone bridge with its own subscription, for watching a run from another machine
(start it before the world's tick 0 and pass the world ``--wait-for viewer``).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from collections import defaultdict
from pathlib import Path

from flowform_protocol import topics
from flowform_rerun import ViewerError
from flowform_rerun.bulk import send_bulk
from flowform_rerun.session import open_live
from flowform_rerun.ticks import RerunLogger
from flowform_services.agent_loop import Stop, decoded_records, next_message
from flowform_services.args import OneLineParser
from flowform_services.bus import Bus, Inbound, ServiceError, add_bus_arguments, fetch_scenario, run_client

SERVICE = "viewer"


#: Ticks sent to Rerun at once: columns for a window cost far less CPU than rows per tick.
WINDOW = 50


class _Window:
    """The messages of a few ticks, shaped like a Recording for ``send_bulk``."""

    def __init__(self) -> None:
        self.messages: dict[str, list[dict]] = defaultdict(list)
        self.ticks: list[int] = []


class LiveView:
    """Feeds complete ticks of a running co-simulation to Rerun (a spawned viewer, or an .rrd
    file as it grows), with the entities and layout of ``flowform view``.

    ``target`` is "spawn" or a file path.  Used by the logger (which holds every tick anyway,
    so watching live costs no extra bus traffic) and by the stand-alone bridge below."""

    def __init__(self, scenario: dict, run_id: str, target: str) -> None:
        try:
            self.rec = open_live(scenario, run_id, target)
        except ViewerError as exc:
            raise ServiceError(f"viewer: {exc}") from None
        self.scenario = scenario
        self.logger = RerunLogger(self.rec, bulk=True)  # everything as columns, a window at a time
        self.logger.log_static(scenario)
        self.window = _Window()
        self.paths: dict[int, list[tuple[float, float]]] = defaultdict(list)

    def tick(self, tick: int, messages: list[tuple[str, dict]]) -> None:
        """One tick's decoded messages (any order); the plan is drawn when it comes."""
        for topic, payload in messages:
            if topic == topics.PLAN:   # the scene is static and logged once; the plan comes at tick 0
                self.logger.log_plan(payload)
                continue
            self.window.messages[topic].append(payload)
            if topics.kind_of(topic) == "pose":
                self.paths[topics.robot_of(topic)].append((payload["x"], payload["y"]))
        self.window.ticks.append(tick)
        if len(self.window.ticks) >= WINDOW:
            self.flush()

    def flush(self) -> None:
        if self.window.ticks:
            send_bulk(self.logger, self.window, self.rec)
        self.window = _Window()

    def close(self) -> None:
        """The last window, and each robot's whole path (static, once: as ``flowform view``)."""
        import numpy as np

        self.flush()
        for i, xy in sorted(self.paths.items()):
            self.logger.log_path(i, np.array(xy))
        self.rec.flush()
        self.rec.disconnect()


def stream(bus: Bus, args: argparse.Namespace) -> int:
    """The stand-alone bridge: its own subscription to the run's /world/log stream."""
    bus.watch_liveliness()
    scenario = fetch_scenario(bus, args.startup_timeout)
    view = LiveView(scenario, args.run_id, str(args.save) if args.save else "spawn")
    last_tick = -1

    def take(item: Inbound) -> str | None:
        """Show one world/log frame; the kind of the event that ended the run, if it holds one."""
        nonlocal last_tick
        messages = decoded_records(item, SERVICE)
        last_tick = messages[0][1]["tick"]
        view.tick(last_tick, messages)
        ends = [payload["kind"] for topic, payload in messages
                if topic == topics.EVENTS and payload["kind"] in topics.END_KINDS]
        return ends[0] if ends else None

    try:
        bus.subscribe(topics.WORLD_LOG)
        bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
        bus.declare_alive()
        while True:
            end = take(next_message(bus, args.startup_timeout if last_tick < 0 else args.tick_timeout, last_tick))
            if end is not None:
                return 1 if end == "fault" else 0
    except Stop as stop:
        verdict = json.loads(stop.args[0])
        # the shutdown travels on its own key and may overtake the last world/log frames: take
        # those up to the tick it names before closing
        deadline = time.monotonic() + args.tick_timeout
        while last_tick < verdict.get("tick", last_tick) and (left := deadline - time.monotonic()) > 0:
            try:
                item = bus.inbox.get(timeout=left)
            except queue.Empty:
                break
            if isinstance(item, Inbound):
                take(item)
        return 0 if verdict.get("ok", False) else 1
    finally:
        view.close()


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.viewer", description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="stream into this .rrd file instead of a spawned viewer")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    return run_client(SERVICE, args, lambda bus: stream(bus, args))


if __name__ == "__main__":
    sys.exit(main())
