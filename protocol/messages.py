"""Typed messages: one class per row of spec.TABLE, with the fields of its schema.

``Pose(robot=2, run_id="paper-7", tick=0, t=0.0, x=1.0, y=2.0, theta=0.5).record()`` gives the
``(topic, payload)`` pair that frames and recordings carry.  The payload holds the fields in
declaration order (the encoded bytes depend on it) without ``robot``, which is in the topic,
and without optional fields left at None.  Give plain ``float`` / ``int`` / ``list`` values
(the encoder refuses numpy arrays).
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from flowform_protocol.topics import topic

Message = tuple[str, dict[str, Any]]


#: Fields that name the topic's index (``{i}`` in spec.TABLE) and are not in the payload.
INDEX_FIELDS = ("robot", "obstacle")


class _Message:
    KIND: ClassVar[str]
    _FIELDS: ClassVar[tuple[str, ...]]
    _INDEX: ClassVar[str | None]

    _VALUES: ClassVar[Callable[[Any], tuple]]

    def payload(self) -> dict[str, Any]:
        """The message as its schema's JSON object."""
        values = self._VALUES(self)  # one C call for all fields (a per-message hot path)
        if None in values:  # fields are plain floats, ints, strings, lists: never equal to None
            return {name: v for name, v in zip(self._FIELDS, values, strict=True) if v is not None}
        return dict(zip(self._FIELDS, values, strict=True))

    def record(self) -> Message:
        """(topic, payload) of this message."""
        return topic(self.KIND, None if self._INDEX is None else getattr(self, self._INDEX)), self.payload()


def _typed(kind: str):
    """Class decorator: a frozen dataclass of ``kind`` whose payload fields are all but its index."""

    def wrap(cls: type) -> type:
        cls = dataclass(frozen=True, slots=True)(cls)
        cls.KIND = kind
        names = [f.name for f in dataclasses.fields(cls)]
        cls._FIELDS = tuple(name for name in names if name not in INDEX_FIELDS)
        cls._INDEX = next((name for name in names if name in INDEX_FIELDS), None)
        getter = operator.attrgetter(*cls._FIELDS)
        cls._VALUES = getter if len(cls._FIELDS) > 1 else (lambda m: (getter(m),))
        return cls

    return wrap


@_typed("clock")
class Clock(_Message):
    run_id: str
    tick: int
    t: float


@_typed("pose")
class Pose(_Message):
    robot: int
    run_id: str
    tick: int
    t: float
    x: float
    y: float
    theta: float


@_typed("obstacle_pose")
class ObstaclePose(_Message):
    obstacle: int
    run_id: str
    tick: int
    t: float
    x: float
    y: float
    theta: float
    u: float
    v: float


@_typed("proximity")
class Proximity(_Message):
    robot: int
    run_id: str
    tick: int
    points: list[list[float]]
    velocities: list[list[float]]


@_typed("bearing")
class Bearing(_Message):
    """Follower i's measurement; ``leader`` only after a re-link (the robot it now follows)."""

    robot: int
    run_id: str
    tick: int
    phi: float
    alpha: float
    leader: int | None = None


@_typed("cmd")
class Command(_Message):
    """A robot's command; ``status`` and ``flow_speed`` only from the leader; ``safety`` only
    (true) on ticks where the safety layer overrode the nominal command."""

    robot: int
    run_id: str
    tick: int
    v: float
    omega: float
    status: str | None = None
    flow_speed: float | None = None
    safety: bool | None = None


@_typed("estimate")
class Estimate(_Message):
    robot: int
    run_id: str
    tick: int
    rho: float
    phi: float
    alpha: float
    covariance: list[float]
    observability: float
    excitation: float | None = None


@_typed("plan")
class Plan(_Message):
    run_id: str
    tick: int
    condition_number: float
    strengths: list[float]
    streamline: list[list[float]]


@_typed("event")
class Event(_Message):
    """Something that happened; ``follower`` and ``leader`` only on a ``join`` event (the robot
    that joined and the robot it follows)."""

    run_id: str
    tick: int
    t: float
    level: str
    kind: str
    source: str
    message: str
    follower: int | None = None
    leader: int | None = None


@_typed("formation")
class Formation(_Message):
    """A formation transformation; ``followers``: [{robot, distance, bearing}, ...]."""

    run_id: str
    tick: int
    t: float
    followers: list[dict[str, Any]]
    transition: float


#: The typed class of every message kind (spec.KINDS).
BY_KIND: dict[str, type[_Message]] = {cls.KIND: cls for cls in (Clock, Pose, ObstaclePose, Proximity, Bearing, Command,
                                                         Estimate, Plan, Event, Formation)}
