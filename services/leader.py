"""Leader service: panel-method planner and streamline tracking for robot 1.

    python -m services.leader [--connect tcp/127.0.0.1:7447] [--run-id ID]

Receives /robot/1/pose of tick k, publishes /robot/1/cmd of tick k (and /leader/plan at k=0).
"""

from __future__ import annotations

import sys

from flowform.nodes import LeaderNode
from flowform.scenario import scenario_from_dict
from flowform_cli.args import OneLineParser
from protocol import topics
from services.agent_loop import decoded, run_agent
from services.bus import Bus, Inbound, add_bus_arguments, fetch_scenario, run_client

SERVICE = "leader"


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m services.leader", description=__doc__.splitlines()[0])
    add_bus_arguments(parser)
    args = parser.parse_args(argv)

    def body(bus: Bus) -> int:
        bus.watch_liveliness()
        node = LeaderNode(scenario_from_dict(fetch_scenario(bus, args.startup_timeout), "world"), args.run_id)
        bus.subscribe(topics.pose(1))
        bus.declare_alive()

        def on_message(item: Inbound) -> list:
            return node.on_tick(decoded("pose", item, SERVICE))

        return run_agent(bus, args.tick_timeout, on_message, args.startup_timeout)

    return run_client(SERVICE, args, body)


if __name__ == "__main__":
    sys.exit(main())
