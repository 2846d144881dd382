"""Viewer bridge: streams a running co-simulation into Rerun, live.

    python -m services.viewer [--save FILE.rrd] [--connect ...] [--run-id ID]

Subscribes to every topic of the run (like the logger) and logs each tick with the same
entities and layout as ``flowform view`` (flowform_cli/view.py), either to a spawned viewer
or, with ``--save``, into an .rrd file as it goes.  It is off the tick's critical path: the
world waits for it to be up before tick 0 (``--wait-for viewer``), never for its output.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from protocol import codec, topics
from services.agent_loop import Stop, next_message
from services.bus import Bus, Inbound, ServiceError, add_bus_arguments, fetch_scenario, run_client

SERVICE = "viewer"
END_KINDS = {"arrived", "collision", "timeout", "stagnation", "fault"}


def stream(bus: Bus, args: argparse.Namespace) -> int:
    try:
        import rerun as rr

        from flowform_cli.view import APP_ID, RerunLogger, _rerun_executable, default_blueprint
    except ImportError:
        raise ServiceError("viewer: rerun-sdk is not installed: pip install 'flowform[viewer]'") from None
    bus.watch_liveliness()
    scenario = fetch_scenario(bus, args.startup_timeout)
    rec = rr.RecordingStream(APP_ID, recording_id=f"live-{args.run_id}", send_properties=False)
    rec.set_log_time_enabled(False)
    blueprint = default_blueprint(scenario)
    if args.save:
        rec.save(args.save, default_blueprint=blueprint)
    else:
        rr.spawn(default_blueprint=blueprint, recording=rec, executable_path=_rerun_executable())
    rec.send_recording_name(f"{args.run_id} (live)")
    logger = RerunLogger(rec, bulk=False)
    logger.log_static(scenario)
    pending: dict[int, list[tuple[str, dict]]] = defaultdict(list)
    last_clock = -1
    end_tick: int | None = None
    try:
        bus.subscribe("/**")
        bus.on_control("shutdown", lambda data: bus.inbox.put(("shutdown", data.decode())))
        bus.declare_alive()
        while end_tick is None or pending:
            item = next_message(bus, args.startup_timeout if last_clock < 0 else args.tick_timeout, last_clock)
            if not isinstance(item, Inbound) or item.topic.startswith("/control"):
                continue
            payload = codec.check(topics.kind_of(item.topic), codec.decode(item.data))
            if item.topic == topics.PLAN:
                logger.log_static(scenario, payload)
                continue
            tick = payload["tick"]
            pending[tick].append((item.topic, payload))
            if item.topic == topics.CLOCK:
                last_clock = tick
            elif item.topic == topics.EVENTS and payload["kind"] in END_KINDS:
                end_tick = tick
            # a tick is drawn once the world is two ticks further (its late estimates are in)
            # or the run has ended
            for k in sorted(t for t in pending if t <= last_clock - 2 or end_tick is not None):
                logger.log_tick(k, pending.pop(k))
        return 0
    except Stop:
        for k in sorted(pending):
            logger.log_tick(k, pending.pop(k))
        return 0
    finally:
        rec.flush()
        rec.disconnect()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.viewer", description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="stream into this .rrd file instead of a spawned viewer")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    return run_client(SERVICE, args, lambda bus: stream(bus, args))


if __name__ == "__main__":
    sys.exit(main())
