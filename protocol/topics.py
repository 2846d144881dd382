"""Topic names, their message kinds and their canonical order, derived from spec.TABLE.

A topic (``/robot/2/bearing``) names a message: it is the MCAP channel topic in a recording
and the record name inside a frame on the bus (protocol/frames.py).  The bus keys are the
*streams* below, prefixed by the run: ``flowform/<run_id><stream>``, e.g.
``flowform/paper-7/world/to/2``.  Two runs with different ids never share a key.

Canonical order: within a tick every recording lists messages in the order of
:func:`channel_topics`: the rows of spec.TABLE (clock, poses, bearings, commands, estimates,
plan, events), robots in index order within a row, whoever produced them and whenever they
arrived.
"""

from __future__ import annotations

import functools
import re
from typing import Any

from flowform.navigation import Status
from flowform_protocol.spec import KINDS, TABLE, MessageSpec, columns_topic, has_robot, in_columns, robots_of, role

__all__ = ["KINDS"]

_SPEC = {spec.kind: spec for spec in TABLE}


@functools.cache  # every message of every tick names its topic; a run has few distinct ones
def topic(kind: str, robot: int | None = None) -> str:
    """The topic of a message kind (of robot ``robot`` for per-robot kinds)."""
    return _SPEC[kind].topic.format(i=robot)


def pose(i: int) -> str:
    return topic("pose", i)


def bearing(i: int) -> str:
    return topic("bearing", i)


def cmd(i: int) -> str:
    return topic("cmd", i)


def estimate(i: int) -> str:
    return topic("estimate", i)


CLOCK = topic("clock")
FORMATION = topic("formation")
PLAN = topic("plan")
EVENTS = topic("event")

#: Event kinds that end a run (the last tick of a recording holds one of them): every way
#: the world ends a run (flowform.navigation.Status), and a fault.
END_KINDS = frozenset({s.value for s in Status if s != Status.RUNNING} | {"fault"})

# Streams: the bus keys that carry frames (protocol/frames.py), one sample per sender per tick.
WORLD_LOG = "/world/log"


def robot_input(i: int | str) -> str:
    """World -> robot i: what robot i may know of tick k (:func:`inputs_of`)."""
    return f"/world/to/{i}"


def robot_output(i: int | str) -> str:
    """Robot i -> world: what robot i computed in tick k (:func:`outputs_of`)."""
    return f"/robot/{i}/out"


def robot_of_stream(stream: str) -> int | None:
    """Robot index of a /robot/<i>/out stream, else None."""
    parts = stream.split("/")
    if len(parts) == 4 and parts[1] == "robot" and parts[3] == "out" and parts[2].isdigit():
        return int(parts[2])
    return None


def group_stream(robots: list[int]) -> str:
    """The stream id of a process hosting ``robots``: ``i`` for one robot, ``a-b`` for the
    consecutive robots a..b of a follower group (``/world/to/a-b``, ``/robot/a-b/out``)."""
    return str(robots[0]) if len(robots) == 1 else f"{robots[0]}-{robots[-1]}"


def parse_range(text: str) -> list[int] | None:
    """``"i"`` -> [i], ``"a-b"`` (a <= b) -> [a..b]; None if it is neither."""
    first, sep, last = text.partition("-")
    if not first.isdigit() or (sep and not last.isdigit()):
        return None
    a, b = int(first), int(last) if sep else int(first)
    return list(range(a, b + 1)) if a <= b else None


def robots_of_stream(stream: str) -> list[int] | None:
    """Robots of a /robot/<i>/out or /robot/<a-b>/out stream, else None."""
    parts = stream.split("/")
    if len(parts) == 4 and parts[1] == "robot" and parts[3] == "out":
        return parse_range(parts[2])
    return None


def robots_of_service(service: str) -> list[int] | None:
    """Robots a service hosts (``leader``, ``follower-<i>``, ``followers-<a>-<b>``), else None."""
    if service == "leader":
        return [1]
    name, _, rest = service.partition("-")
    if name == "follower" and rest.isdigit():
        return [int(rest)]
    if name == "followers":
        return parse_range(rest)
    return None


def moving_obstacles(scenario_dict: dict[str, Any]) -> tuple[int, ...]:
    """Indices of the obstacles of a (normalised) scenario that move (flowform/motion.py)."""
    return tuple(k for k, o in enumerate(scenario_dict["obstacles"]) if o.get("motion"))


@functools.cache
def inputs_of(robot: int, moving: tuple[int, ...] = ()) -> tuple[tuple[str, int], ...]:
    """(topic, tick offset) of what ``robot`` receives in its input frame of tick k, in a run
    whose obstacles ``moving`` move (the leader its pose of k and the moving obstacles' poses;
    follower i its bearing of k and robot i-1's command of k-1)."""
    out = []
    for spec in TABLE:
        for route in spec.receivers:
            if route.to != role(robot):
                continue
            if route.every:
                out += [(topic(spec.kind, k), route.tick_offset) for k in robots_of(spec, 0, moving)]
            elif has_robot(spec, robot - route.robot_offset):
                out.append((topic(spec.kind, robot - route.robot_offset), route.tick_offset))
    return tuple(out)


def _sent_by(robot: int) -> list[MessageSpec]:
    return [spec for spec in TABLE if spec.sender == "robot" and has_robot(spec, robot)]


@functools.cache
def outputs_of(robot: int) -> tuple[str, ...]:
    """Topics ``robot`` may send in its output frame, in canonical order (cmd first)."""
    return tuple(topic(spec.kind, robot) for spec in _sent_by(robot))


def expected_outputs(robot: int, tick: int) -> tuple[str, ...]:
    """Topics ``robot`` sends in its output frame of ``tick`` (the plan only at tick 0)."""
    return _expected_outputs(robot, tick == 0)


@functools.lru_cache(maxsize=4096)
def _expected_outputs(robot: int, first: bool) -> tuple[str, ...]:
    return tuple(topic(spec.kind, robot) for spec in _sent_by(robot) if spec.ticks != "first" or first)


def world_outputs(n_robots: int, moving: tuple[int, ...] = ()) -> list[str]:
    """Topics the world itself publishes in a tick of an n-robot run (events only on some)."""
    return [topic(spec.kind, i) for spec in TABLE if spec.sender == "world" for i in robots_of(spec, n_robots, moving)]


def channel_topics(n_robots: int, moving: tuple[int, ...] = ()) -> list[tuple[str, str]]:
    """(topic, kind) of every channel of an n-robot run whose obstacles ``moving`` move, in
    canonical order."""
    return [(topic(spec.kind, i), spec.kind) for spec in TABLE for i in robots_of(spec, n_robots, moving)]


def recorded_channels(n_robots: int, moving: tuple[int, ...] = ()) -> list[tuple[str, str, bool]]:
    """(channel topic, kind, in columns) of every channel of a recording, in canonical order:
    a row stored in columns (spec.in_columns) is one channel ``/robot/*/pose``, the others one
    channel per topic (:func:`channel_topics`)."""
    out = []
    for spec in TABLE:
        indices = robots_of(spec, n_robots, moving)
        if in_columns(spec):
            out += [(columns_topic(spec), spec.kind, True)] if indices else []
        else:
            out += [(topic(spec.kind, i), spec.kind, False) for i in indices]
    return out


#: The recording channel of each row stored in columns -> its kind.
COLUMNS = {columns_topic(spec): spec.kind for spec in TABLE if in_columns(spec)}


def spec_columns_topic(kind: str) -> str | None:
    """The recording channel of a kind stored in columns (``/robot/*/pose``), else None."""
    return columns_topic(_SPEC[kind]) if in_columns(_SPEC[kind]) else None


#: The columns channels of the per-robot kinds of every tick (also the topics of their
#: packed records on the bus, protocol/frames.py).
POSES, BEARINGS, COMMANDS, ESTIMATES = (columns_topic(_SPEC[kind]) for kind in ("pose", "bearing", "cmd", "estimate"))


def _pattern(spec: MessageSpec) -> str:
    return "^" + re.escape(spec.topic).replace(re.escape("{i}"), r"(?P<i>\d+)") + "$"


_MATCHERS = [(re.compile(_pattern(spec)), spec) for spec in TABLE]


@functools.lru_cache(maxsize=1 << 16)  # every message; a run has few topics (bounded: a rogue may send many)
def _parse(name: str) -> tuple[str, int | None]:
    for matcher, spec in _MATCHERS:
        match = matcher.match(name)
        if match:
            index = int(match.group("i")) if "i" in matcher.groupindex else (1 if spec.robots == "leader" else None)
            return spec.kind, index
    raise ValueError(f"unknown topic '{name}'")


def every_tick(name: str) -> bool:
    """Whether a topic has a message in every tick (rather than at tick 0 or on some ticks)."""
    return _SPEC[kind_of(name)].ticks == "every"


def kind_of(name: str) -> str:
    """Message kind of a topic ('pose', 'cmd', ...); ValueError for an unknown topic."""
    return _parse(name)[0]


def robot_of(name: str) -> int | None:
    """Robot index of a per-robot topic, else None; ValueError for an unknown topic."""
    return _parse(name)[1]


@functools.cache
def _rank(n_robots: int, moving: tuple[int, ...]) -> dict[str, int]:
    return {name: k for k, (name, _) in enumerate(channel_topics(n_robots, moving))}


def topic_rank(n_robots: int, moving: tuple[int, ...] = ()) -> dict[str, int]:
    """Topic -> position in the canonical order."""
    return dict(_rank(n_robots, moving))


def key_expr(run_id: str, stream: str = "") -> str:
    """Zenoh key expression of a stream (or stream pattern, or control or liveliness key such
    as ``/control/claim``) in a run; with no stream, the run's prefix ``flowform/<run_id>``."""
    return f"flowform/{run_id}{stream}"


def service_name(robot: int) -> str:
    """The service (process and liveliness token) name of robot i: ``leader`` or ``follower-<i>``."""
    return "leader" if robot == 1 else f"follower-{robot}"


def group_service_name(robots: list[int]) -> str:
    """The service name of a process hosting followers ``robots`` (consecutive):
    ``follower-<i>`` for one, ``followers-<a>-<b>`` for a group."""
    return service_name(robots[0]) if len(robots) == 1 else f"followers-{robots[0]}-{robots[-1]}"

