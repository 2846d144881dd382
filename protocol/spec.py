"""The protocol as one table: every message kind, its topic, who sends it, who receives it.

Everything else is derived from :data:`TABLE`:

* topic names, their kinds and their robots, and the canonical order of a tick (topics.py);
* what each robot receives in its input frame and may send in its output frame (the world's
  routes, the services' checks);
* what each participant produces in a tick (what ``flowform replay`` compares);
* the MCAP channels of a recording (recording.py);
* the topic table of ``protocol/README.md`` (:func:`markdown_table`; a test keeps them equal).

A new message type is a schema file in ``schemas/``, one row here, one typed class in
``messages.py``, and the code that makes and uses it.

Robots are numbered 1..n; robot 1 is the leader, robots 2..n followers; follower i follows
robot i-1.  A row's ``robots`` says which robots the topic exists for: ``None`` (one topic for
the run), ``"leader"`` (robot 1), ``"followers"`` (2..n) or ``"all"`` (1..n), or ``"moving"``:
the moving obstacles, by their index in the scenario's ``obstacles`` (from 0).
"""

from __future__ import annotations

from dataclasses import dataclass


def role(robot: int) -> str:
    """'leader' for robot 1, else 'follower'."""
    return "leader" if robot == 1 else "follower"


@dataclass(frozen=True)
class Delivery:
    """An input-frame route: the robot ``robot_offset`` places after the message's own robot
    (or, with ``every``, the robot whatever the message's index), when it has role ``to``,
    receives in its input frame of tick k the message of tick ``k + tick_offset`` (none while
    that is negative)."""

    to: str
    robot_offset: int = 0
    tick_offset: int = 0
    every: bool = False  # the receiver gets the message of every index (e.g. all obstacles)


@dataclass(frozen=True)
class MessageSpec:
    """One message type.

    Attributes:
        kind: schema name (``schemas/<kind>.schema.json``) and MCAP schema ``flowform.<kind>``.
        topic: topic pattern; ``{i}`` is the robot index.
        robots: which robots the topic exists for (module docstring).
        sender: ``"world"``, or ``"robot"``: the topic's own robot sends it in its output frame.
        receivers: the input frames that carry it; every message also goes to ``world/log``.
        ticks: ``"every"`` tick, ``"first"`` (tick 0 only) or ``"some"`` ticks (events).
        what: one line for the documentation.
    """

    kind: str
    topic: str
    robots: str | None
    sender: str
    receivers: tuple[Delivery, ...]
    ticks: str
    what: str


#: The protocol, in canonical order: within a tick every frame of world/log and every
#: recording lists messages in this order (rows first, then robot index).
TABLE: tuple[MessageSpec, ...] = (
    MessageSpec("clock", "/clock", None, "world", (), "every", "tick k and its sim time"),
    MessageSpec("formation", "/formation", None, "world", (Delivery("follower", every=True),), "some",
                "new desired (rho_d, phi_d) of some followers from tick k on (schedule or live command)"),
    MessageSpec("pose", "/robot/{i}/pose", "all", "world", (Delivery("leader"),), "every",
                "true pose of robot i"),
    MessageSpec("obstacle_pose", "/obstacle/{i}/pose", "moving", "world", (Delivery("leader", every=True),), "every",
                "pose and velocity of moving obstacle i (its index in the scenario's obstacles)"),
    MessageSpec("proximity", "/robot/{i}/proximity", "all", "world",
                (Delivery("leader"), Delivery("follower")), "some",
                "obstacle points near robot i, in its body frame (its range sensor); only when there are any"),
    MessageSpec("bearing", "/robot/{i}/bearing", "followers", "world", (Delivery("follower"),), "every",
                "noisy bearing and relative heading measured by follower i"),
    MessageSpec("cmd", "/robot/{i}/cmd", "all", "robot", (Delivery("follower", robot_offset=1, tick_offset=-1),),
                "every", "command (v, omega) of robot i; the leader's adds status and flow speed"),
    MessageSpec("estimate", "/robot/{i}/estimate", "followers", "robot", (), "every",
                "UKF estimate of follower i's relative state, covariance, observability"),
    MessageSpec("plan", "/leader/plan", "leader", "robot", (), "first",
                "the leader's vortex strengths and planned streamline"),
    MessageSpec("event", "/events", None, "world", (), "some",
                "start, end of the run, faults, re-links, late joins (with follower and leader)"),
)

#: Message kinds, in table order.
KINDS: tuple[str, ...] = tuple(spec.kind for spec in TABLE)

_TICKS_TEXT = {"every": "every tick", "first": "tick 0", "some": "some ticks"}
_ROBOTS_TEXT = {None: "-", "moving": "moving obstacles", "leader": "i = 1", "followers": "i = 2..n", "all": "i = 1..n"}


def robots_of(spec: MessageSpec, n_robots: int, moving: tuple[int, ...] = ()) -> list[int | None]:
    """The indices a row's topic exists for in an n-robot run whose obstacles ``moving`` move
    (``[None]``: run-wide)."""
    if spec.robots is None:
        return [None]
    if spec.robots == "moving":
        return list(moving)
    first = {"leader": 1, "all": 1, "followers": 2}[spec.robots]
    last = 1 if spec.robots == "leader" else n_robots
    return list(range(first, last + 1))


def has_robot(spec: MessageSpec, robot: int) -> bool:
    """Whether robot ``robot`` (>= 1) has this row's topic (in a run large enough)."""
    return {"all": robot >= 1, "leader": robot == 1, "followers": robot >= 2}.get(spec.robots, False)


def in_columns(spec: MessageSpec) -> bool:
    """Whether a recording stores this row as one message per tick holding every index
    (protocol/columns.py): the rows of a message per robot (or moving obstacle) every tick."""
    return spec.ticks == "every" and spec.robots in ("all", "followers", "moving")


def columns_topic(spec: MessageSpec) -> str:
    """The recording's channel of a row stored in columns: its topic with ``*`` for the index."""
    return spec.topic.replace("{i}", "*")


def markdown_table() -> str:
    """The topic table of protocol/README.md."""
    lines = ["| topic | kind (schema) | robots | sent by | in the input frame of | when | what |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for spec in TABLE:
        topic = spec.topic.replace("{i}", "<i>")
        sender = "world" if spec.sender == "world" else ("leader" if spec.robots == "leader" else "robot i")
        routes = []
        for d in spec.receivers:
            who = "robot i" if d.robot_offset == 0 else f"robot i+{d.robot_offset}"
            tick = "tick k" if d.tick_offset == 0 else f"tick k{d.tick_offset:+d}"
            routes.append(f"the {d.to} ({tick})" if d.every else f"{who} if a {d.to} ({tick})")
        lines.append(f"| `{topic}` | `{spec.kind}` | {_ROBOTS_TEXT[spec.robots]} | {sender} | "
                     f"{', '.join(routes) or '-'} | {_TICKS_TEXT[spec.ticks]} | {spec.what} |")
    return "\n".join(lines)
