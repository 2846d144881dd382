"""Follower service: UKF + feedback-linearising control for robot i >= 2, or for a group.

    python -m flowform_services.follower [--index I | --index A-B] [--group-size K]
        [--connect tcp/127.0.0.1:7447] [--run-id ID]

Without --index (a scaled compose replica) it claims a free index from the world, or, with
--group-size K (env FLOWFORM_GROUP_SIZE), up to K consecutive free indices.  Started after
tick 0 it claims the next free late-join slot (formation.late_join, the tail of the cascade)
and joins the run; with none free the claim is refused in one line.  The input frame
of tick k holds /robot/<i>/bearing of tick k and /robot/<i-1>/cmd of tick k-1 (none at k=0);
the output frame /robot/<i>/cmd and /robot/<i>/estimate.  A group A-B (service
followers-A-B) gets one frame on /world/to/A-B holding every member's input records and sends
one on /robot/A-B/out holding every member's output records; its filters run as one batch.
"""

from __future__ import annotations

import argparse
import os
import sys

from flowform_protocol import topics
from flowform_protocol.nodes import FollowerGroupNode, FollowerNode
from flowform_services.agent_loop import run_agent
from flowform_services.args import OneLineParser
from flowform_services.bus import Bus, ServiceError, add_bus_arguments, run_client, run_scenario, world_wait
from flowform_services.scheduling import add_priority_argument


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.follower", description=__doc__.splitlines()[0])
    parser.add_argument("--index", type=_indices, default=os.environ.get("FLOWFORM_INDEX") or None,
                        help="robot index i >= 2, or a range A-B of them (env FLOWFORM_INDEX)")
    parser.add_argument("--group-size", type=int, default=os.environ.get("FLOWFORM_GROUP_SIZE") or "1",
                        help="without --index: claim up to this many consecutive indices (env FLOWFORM_GROUP_SIZE)")
    add_bus_arguments(parser)
    add_priority_argument(parser)
    args = parser.parse_args(argv)
    if args.group_size < 1:
        parser.error(f"--group-size must be >= 1, got {args.group_size}")

    def body(bus: Bus) -> int:
        bus.watch_liveliness()
        scenario = run_scenario(bus, args.startup_timeout)
        robots = args.index
        if robots is None:
            reply = bus.query("claim", args.startup_timeout, f"count={args.group_size}")
            index, count = reply.get("index"), reply.get("count", 1)
            if index is not None and not (type(index) is int and type(count) is int and count >= 1):
                raise ServiceError(f"follower: the answer on control/claim is not an index: {str(reply)[:80]}")
            if index is None and isinstance(reply.get("reason"), str):
                raise ServiceError(f"follower: the world refused the claim: {reply['reason'][:200]}")
            if index is None:
                raise ServiceError(f"follower: the world has no free follower index (all 2..{scenario.n_robots} "
                                   "taken): more follower replicas than the world's --followers (set "
                                   "FLOWFORM_FOLLOWERS to the follower scale)")
            robots = list(range(index, index + min(count, scenario.n_robots)))
            bus.service = topics.group_service_name(robots)
        if not 2 <= robots[0] <= robots[-1] <= scenario.n_robots:
            raise ServiceError(f"follower: --index {topics.group_stream(robots)} outside 2..{scenario.n_robots} "
                               "for this scenario")
        node = (FollowerNode(scenario, args.run_id, robots[0]) if len(robots) == 1
                else FollowerGroupNode(scenario, args.run_id, robots))
        node.batch.warm()  # the kernels loaded before the world hears of this process, not at tick 0
        return run_agent(bus, node, world_wait(args.tick_timeout), args.startup_timeout + world_wait(args.tick_timeout))

    return run_client(topics.group_service_name(args.index) if args.index else "follower", args, body)


def _indices(text: str) -> list[int]:
    """--index I or A-B (A <= B) as the list of robot indices."""
    robots = topics.parse_range(text.strip())
    if robots is None:
        raise argparse.ArgumentTypeError(f"expected a robot index I or a range A-B with A <= B, got '{text}'")
    return robots


if __name__ == "__main__":
    sys.exit(main())
