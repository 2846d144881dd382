"""Follower service: UKF + feedback-linearising control for robot i >= 2.

    python -m flowform_services.follower [--index I] [--connect tcp/127.0.0.1:7447] [--run-id ID]

Without --index (a scaled compose replica) it claims a free index from the world.  The input
frame of tick k holds /robot/<i>/bearing of tick k and /robot/<i-1>/cmd of tick k-1 (none at
k=0); the output frame /robot/<i>/cmd and /robot/<i>/estimate.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from flowform.nodes import FollowerNode
from flowform.scenario import scenario_from_dict
from flowform_protocol import codec, topics
from flowform_services.agent_loop import run_agent
from flowform_services.args import OneLineParser
from flowform_services.bus import Bus, ServiceError, add_bus_arguments, fetch_scenario, run_client


def follower_inputs(node: FollowerNode, service: str) -> Callable[[dict[str, dict]], list]:
    """Step the node on one input frame: bearing(k), and robot i-1's cmd(k-1) from k = 1."""
    bearing_topic, lead_topic = topics.bearing(node.index), topics.cmd(node.index - 1)

    def on_inputs(messages: dict[str, dict]) -> list:
        bearing = messages.get(bearing_topic)
        if bearing is None:
            raise ServiceError(f"{service}: input frame without {bearing_topic}")
        lead = messages.get(lead_topic)
        k = bearing["tick"]
        if (lead is None) != (k == 0) or (lead is not None and lead["tick"] != k - 1):
            raise ServiceError(f"{service}: input frame of tick {k} needs {lead_topic} of tick {k - 1}")
        return node.on_tick(bearing, lead)

    return on_inputs


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.follower", description=__doc__.splitlines()[0])
    parser.add_argument("--index", type=int, default=int(os.environ["FLOWFORM_INDEX"])
                        if os.environ.get("FLOWFORM_INDEX") else None, help="robot index i >= 2 (env FLOWFORM_INDEX)")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)

    def body(bus: Bus) -> int:
        bus.watch_liveliness()
        scenario = scenario_from_dict(fetch_scenario(bus, args.startup_timeout), "world")
        index = args.index
        if index is None:
            index = codec.decode(bus.query("claim", args.startup_timeout))["index"]
            if index is None:
                raise ServiceError(f"follower: the world has no free follower index (all 2..{scenario.n_robots} taken)")
            bus.service = f"follower-{index}"
        if not 2 <= index <= scenario.n_robots:
            raise ServiceError(f"follower: --index {index} outside 2..{scenario.n_robots} for this scenario")
        on_inputs = follower_inputs(FollowerNode(scenario, args.run_id, index), bus.service)
        return run_agent(bus, index, args.tick_timeout, on_inputs, args.startup_timeout)

    return run_client(f"follower-{args.index}" if args.index else "follower", args, body)


if __name__ == "__main__":
    sys.exit(main())
