"""Follower service: UKF + feedback-linearising control for robot i >= 2.

    python -m flowform_services.follower [--index I] [--connect tcp/127.0.0.1:7447] [--run-id ID]

Without --index (a scaled compose replica) it claims a free index from the world.  The input
frame of tick k holds /robot/<i>/bearing of tick k and /robot/<i-1>/cmd of tick k-1 (none at
k=0); the output frame /robot/<i>/cmd and /robot/<i>/estimate.
"""

from __future__ import annotations

import os
import sys

from flowform.scenario import scenario_from_dict
from flowform_protocol import codec, topics
from flowform_protocol.nodes import FollowerNode
from flowform_services.agent_loop import run_agent
from flowform_services.args import OneLineParser
from flowform_services.bus import Bus, ServiceError, add_bus_arguments, fetch_scenario, run_client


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
                raise ServiceError(f"follower: the world has no free follower index (all 2..{scenario.n_robots} "
                                   "taken): more follower replicas than the world's --followers (set "
                                   "FLOWFORM_FOLLOWERS to the follower scale)")
            bus.service = topics.service_name(index)
        if not 2 <= index <= scenario.n_robots:
            raise ServiceError(f"follower: --index {index} outside 2..{scenario.n_robots} for this scenario")
        return run_agent(bus, FollowerNode(scenario, args.run_id, index), args.tick_timeout, args.startup_timeout)

    return run_client(topics.service_name(args.index) if args.index else "follower", args, body)


if __name__ == "__main__":
    sys.exit(main())
