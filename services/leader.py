"""Leader service: panel-method planner and streamline tracking for robot 1.

    python -m flowform_services.leader [--connect tcp/127.0.0.1:7447] [--run-id ID]

Input frame of tick k: /robot/1/pose; output frame: /robot/1/cmd (and /leader/plan at k=0).
"""

from __future__ import annotations

import sys

from flowform_protocol.nodes import LeaderNode
from flowform_services.agent_loop import run_agent
from flowform_services.args import OneLineParser
from flowform_services.bus import Bus, add_bus_arguments, run_client, run_scenario, world_wait
from flowform_services.scheduling import add_priority_argument

SERVICE = "leader"


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.leader", description=__doc__.splitlines()[0])
    add_bus_arguments(parser)
    add_priority_argument(parser)
    args = parser.parse_args(argv)

    def body(bus: Bus) -> int:
        bus.watch_liveliness()
        node = LeaderNode(run_scenario(bus, args.startup_timeout), args.run_id)
        return run_agent(bus, node, world_wait(args.tick_timeout), args.startup_timeout + world_wait(args.tick_timeout))

    return run_client(SERVICE, args, body)


if __name__ == "__main__":
    sys.exit(main())
