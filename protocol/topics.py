"""Topic names, their message kinds and their canonical order.

A topic (``/robot/2/bearing``) names a message: it is the MCAP channel topic in a recording
and the record name inside a frame on the bus (protocol/frames.py).  The bus keys are the
*streams* below, prefixed by the run: ``flowform/<run_id><stream>``, e.g.
``flowform/paper-7/world/to/2``.  Two runs with different ids never share a key.

Canonical order: within a tick every recording lists messages in the order of
:func:`channel_topics` (clock, poses 1..n, bearings 2..n, commands 1..n, estimates 2..n, plan,
events), whoever produced them and whenever they arrived.
"""

from __future__ import annotations

import functools
import re

KINDS = ("clock", "pose", "bearing", "cmd", "estimate", "plan", "event")

CLOCK = "/clock"
PLAN = "/leader/plan"
EVENTS = "/events"
_ROBOT = re.compile(r"^/robot/(\d+)/(pose|bearing|cmd|estimate)$")


def pose(i: int) -> str:
    return f"/robot/{i}/pose"


def bearing(i: int) -> str:
    return f"/robot/{i}/bearing"


def cmd(i: int) -> str:
    return f"/robot/{i}/cmd"


def estimate(i: int) -> str:
    return f"/robot/{i}/estimate"


#: Event kinds that end a run (the last tick of a recording holds one of them).
END_KINDS = frozenset({"arrived", "collision", "timeout", "stagnation", "fault"})

# Streams: the bus keys that carry frames (protocol/frames.py), one sample per sender per tick.
WORLD_LOG = "/world/log"


def robot_input(i: int | str) -> str:
    """World -> robot i: what robot i may know of tick k (its pose, or its bearing and its
    leader's command of tick k-1)."""
    return f"/world/to/{i}"


def robot_output(i: int | str) -> str:
    """Robot i -> world: what robot i computed in tick k (command, estimate, plan)."""
    return f"/robot/{i}/out"


def inputs_of(i: int) -> list[tuple[str, int]]:
    """(topic, tick offset) of what robot i receives in the input frame of tick k: the leader
    its pose of k; follower i its bearing of k and robot i-1's command of k-1 (from k = 1)."""
    return [(pose(1), 0)] if i == 1 else [(bearing(i), 0), (cmd(i - 1), -1)]


def outputs_of(i: int) -> list[str]:
    """Topics robot i may send in its output frame (cmd first; the plan only at tick 0)."""
    return [cmd(1), PLAN] if i == 1 else [cmd(i), estimate(i)]


def robot_of_stream(stream: str) -> int | None:
    """Robot index of a /robot/<i>/out stream, else None."""
    parts = stream.split("/")
    if len(parts) == 4 and parts[1] == "robot" and parts[3] == "out" and parts[2].isdigit():
        return int(parts[2])
    return None


def channel_topics(n_robots: int) -> list[tuple[str, str]]:
    """(topic, kind) of every channel of an n-robot run, in canonical order."""
    out = [(CLOCK, "clock")]
    out += [(pose(i), "pose") for i in range(1, n_robots + 1)]
    out += [(bearing(i), "bearing") for i in range(2, n_robots + 1)]
    out += [(cmd(i), "cmd") for i in range(1, n_robots + 1)]
    out += [(estimate(i), "estimate") for i in range(2, n_robots + 1)]
    out += [(PLAN, "plan"), (EVENTS, "event")]
    return out


@functools.cache  # called for every message on the hot paths; a run has few distinct topics
def kind_of(topic: str) -> str:
    """Message kind of a topic ('pose', 'cmd', ...); ValueError for an unknown topic."""
    fixed = {CLOCK: "clock", PLAN: "plan", EVENTS: "event"}
    if topic in fixed:
        return fixed[topic]
    match = _ROBOT.match(topic)
    if not match:
        raise ValueError(f"unknown topic '{topic}'")
    return match.group(2)


@functools.cache
def robot_of(topic: str) -> int | None:
    """Robot index of a /robot/<i>/... topic, else None."""
    match = _ROBOT.match(topic)
    return int(match.group(1)) if match else None


@functools.cache
def _rank(n_robots: int) -> dict[str, int]:
    return {topic: k for k, (topic, _) in enumerate(channel_topics(n_robots))}


def topic_rank(n_robots: int) -> dict[str, int]:
    """Topic -> position in the canonical order."""
    return dict(_rank(n_robots))


def key_expr(run_id: str, topic: str) -> str:
    """Zenoh key expression of a topic in a run."""
    return f"flowform/{run_id}{topic}"
