"""Follower service: UKF + feedback-linearising control for robot i >= 2.

    python -m services.follower [--index I] [--connect tcp/127.0.0.1:7447] [--run-id ID]

Without --index (a scaled compose replica) it claims a free index from the world.  Tick k
needs /robot/<i>/bearing of tick k and /robot/<i-1>/cmd of tick k-1 (none at k=0); they may
arrive in either order, so both are buffered by tick and the step runs when both are there.
"""

from __future__ import annotations

import os
import sys

from flowform.nodes import FollowerNode
from flowform.scenario import scenario_from_dict
from flowform_cli.args import OneLineParser
from protocol import codec, topics
from services.agent_loop import decoded, run_agent
from services.bus import Bus, Inbound, ServiceError, add_bus_arguments, fetch_scenario, run_client


class TickJoin:
    """Pairs bearing(k) with leader cmd(k-1), in tick order, whatever the arrival order."""

    def __init__(self, node: FollowerNode, service: str) -> None:
        self.node = node
        self.service = service
        self.index = node.index
        self.next_tick = 0
        self.bearings: dict[int, dict] = {}
        self.leader_cmds: dict[int, dict] = {}

    def on_message(self, item: Inbound) -> list:
        if item.topic == topics.bearing(self.index):
            msg = decoded("bearing", item, self.service)
            self.bearings[msg["tick"]] = msg
        elif item.topic == topics.cmd(self.index - 1):
            msg = decoded("cmd", item, self.service)
            self.leader_cmds[msg["tick"]] = msg
        out = []
        k = self.next_tick
        while k in self.bearings and (k == 0 or k - 1 in self.leader_cmds):
            out += self.node.on_tick(self.bearings.pop(k), self.leader_cmds.pop(k - 1, None))
            k += 1
        self.next_tick = k
        return out


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m services.follower", description=__doc__.splitlines()[0])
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
        join = TickJoin(FollowerNode(scenario, args.run_id, index), bus.service)
        bus.subscribe(topics.bearing(index))
        bus.subscribe(topics.cmd(index - 1))
        bus.declare_alive()
        return run_agent(bus, args.tick_timeout, join.on_message, args.startup_timeout)

    return run_client(f"follower-{args.index}" if args.index else "follower", args, body)


if __name__ == "__main__":
    sys.exit(main())
