"""World service: clock master, owner of the true state and of all randomness.

    python -m flowform_services.world --scenario scenarios/paper.yaml [--listen tcp/127.0.0.1:7447]
        [--run-id ID] [--seed S] [--followers N] [--late-join K] [--realtime]

Per tick k (flowform.world, protocol/README.md): send each robot its input frame (the
leader its pose; follower i its bearing and robot i-1's command of tick k-1); wait for every
robot's output frame of tick k; integrate; publish the whole tick as one frame on /world/log
(its own records in canonical order, the robots' as they sent them, the per-robot kinds as
packed records: protocol/README.md; the logger's and viewers' stream); next tick.  At the end it waits until
the logger confirms the last tick is written, then tells everyone to shut down.  A service
that dies (its liveliness token disappears) or stalls (no output within --tick-timeout) ends
the run with an error event naming the service and the tick; exit 1 (unless the scenario says
formation.on_loss: relink and it is a follower: then the cascade re-links around it).  With
--late-join K (formation.late_join) it starts without the last K followers, and a follower
hosted later joins behind the tail at a tick boundary (protocol/README.md, Late joiners).  A scenario that does
not load, or whose leader's streamline cannot reach the goal (flowform.preflight), is refused
with one line before the bus opens; exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time
from urllib.parse import unquote

import numpy as np

from flowform import fpmath
from flowform.navigation import Status
from flowform.preflight import require_reachable
from flowform.scenario import ScenarioError, load_scenario, parse_setpoints
from flowform_protocol import codec, frames, packed, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.columns import Table, concat, table_of
from flowform_protocol.nodes import WorldNode, command_arrays, input_frame
from flowform_protocol.recording import scenario_json
from flowform_services.args import OneLineParser, fail
from flowform_services.bus import Bus, Inbound, ServiceError, add_bus_arguments, install_signal_handlers, lease
from flowform_services.rejects import Rejects, conflict
from flowform_services.scheduling import add_priority_argument, apply_priority
from flowform_services.security import SecurityError, certs_from

SERVICE = "world"


def check_output_frame(frame: bytes, robot: int, tick: int, allowed: set[str], run_id: str | None = None
                       ) -> tuple[list[frames.Checked], dict]:
    """The checked records of robot ``robot``'s output frame of ``tick`` and its command payload.

    MessageError unless every record matches its schema, is one of ``allowed``, belongs to
    ``tick`` (and to ``run_id`` if given) and appears once, and the frame holds the robot's cmd."""
    return _check_records(frames.decode_checked(frame), robot, tick, allowed, run_id)


def _check_group(checked: list[frames.Checked], robots: list[int], tick: int, run_id: str | None = None
                 ) -> tuple[Table, Table | None]:
    """The commands and estimates tables of a follower group's output frame of ``tick`` (its
    records, checked: frames.check) whose members ``robots`` are in the run: two columns
    records (protocol/frames.py), the commands of exactly those robots, estimates of some of
    them, of ``tick`` (and ``run_id`` if given)."""
    tables: dict[str, Table] = {}
    stream = topics.group_stream(robots) if robots else "(none)"
    for topic, _, payload in checked:
        if not isinstance(payload, Table) or topic not in (topics.COMMANDS, topics.ESTIMATES):
            raise MessageError(f"{topic} is not an output of the group {stream} (its members' cmd and estimate "
                               "come as packed records)")
        if topic in tables:
            raise MessageError(f"{topic} twice in one frame")
        head = payload.common
        if head["tick"] != tick:
            raise MessageError(f"{topic}: tick {head['tick']}, expected {tick}")
        if run_id is not None and head["run_id"] != run_id:
            raise MessageError(f"{topic}: run id '{str(head['run_id'])[:40]}', expected '{run_id}'")
        tables[topic] = payload
    command = tables.get(topics.COMMANDS)
    if command is None:
        raise MessageError(f"no {topics.COMMANDS} in the frame")
    if command.robots != robots:
        raise MessageError(f"{topics.COMMANDS}: commands of robots {command.robots[:8]}, expected {robots[:8]}")
    estimate = tables.get(topics.ESTIMATES)
    if estimate is not None and not set(estimate.robots) <= set(robots):
        raise MessageError(f"{topics.ESTIMATES}: estimates of robots outside the group {stream}")
    return command, estimate


def _check_records(checked: list[frames.Checked], robot: int, tick: int, allowed: set[str],
                   run_id: str | None = None) -> tuple[list[frames.Checked], dict]:
    seen: set[str] = set()
    command = None
    for topic, _, payload in checked:
        if topic not in allowed:
            raise MessageError(f"{topic} is not an output of robot {robot}")
        if topic in seen:
            raise MessageError(f"{topic} twice in one frame")
        if payload["tick"] != tick:
            raise MessageError(f"{topic}: tick {payload['tick']}, expected {tick}")
        if run_id is not None and payload["run_id"] != run_id:
            raise MessageError(f"{topic}: run id '{str(payload['run_id'])[:40]}', expected '{run_id}'")
        seen.add(topic)
        if topic == topics.cmd(robot):
            command = payload
    if command is None:
        raise MessageError(f"no {topics.cmd(robot)} in the frame")
    return checked, command


#: Seconds the world waits, once every seat is taken by a replica that claimed it, for a
#: further replica (a compose scale larger than --followers) before tick 0.
CLAIM_SETTLE = 3.0
#: Seconds a fault in start-up waits for a logger that has not joined yet, to be recorded.
LOGGER_GRACE = 8.0


class WorldService:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        scenario = load_scenario(args.scenario).with_overrides(seed=args.seed, followers=args.followers,
                                                               duration=args.duration, late_join=args.late_join)
        # before the bus opens: a leader that cannot reach the goal is refused in seconds
        check = require_reachable(scenario)
        if not check.ok:
            print(f"world: warning: {check.message}", file=sys.stderr, flush=True)
        self.scenario = scenario
        self.run_id = args.run_id
        self.node = WorldNode(scenario, self.run_id)
        self.relinks = scenario.formation["on_loss"] == "relink"
        self.n = scenario.n_robots
        self.required = self.n - scenario.formation.get("late_join", 0)  # robots 1..required host at tick 0
        self.started = False
        self.bus = Bus.open_router(SERVICE, self.run_id, args.listen, certs_from(args.certs),
                                   lease_s=lease(args.tick_timeout))
        self.alive: set[str] = set()
        self.claimed: set[int] = set()
        self.hosts: dict[str, list[int]] = {}  # robot service -> its robots, fixed at start-up
        self.refused_claims = 0  # replicas that found no free index: a compose scale above --followers
        self.logged_tick = -1
        self.lateness: list[float] = []
        self.moving = topics.moving_obstacles(scenario.data)
        self.rank = topics.topic_rank(self.n, self.moving)
        self.outputs_of = {i: set(topics.outputs_of(i)) for i in range(1, self.n + 1)}
        # what the tick in progress has so far, for its world/log frame: its records (the
        # world's own, the lone robots' as they sent them), its poses and bearings as columns
        # records, and each follower group's packed records as it sent them (_start_partial)
        self.partial: list[tuple[str, bytes]] = []
        self.partial_columns: list[frames.Record] = []
        self.partial_groups: list[frames.Record] = []
        self.bearing_data: bytes | None = None  # the bearings' packed message (columns_data)
        self.group_outputs: list[tuple[Table, Table | None]] = []
        self.single_commands: dict[int, dict] = {}
        self.partial_tick = -1  # ... which is this tick
        self.logged_through = -1  # the last tick published on /world/log
        self.rejects = Rejects(SERVICE)
        # the output frames taken, by key: of the tick in progress, and of the one before
        self.accepted: tuple[dict[str, bytes], dict[str, bytes]] = ({}, {})

    def _claim(self, params: str) -> bytes:
        """A free follower index for a replica that was not given one (compose --scale), or
        with ``count=K`` up to K consecutive free indices (a group): {"index": a, "count": c}."""
        _, _, text = params.partition("count=")
        count = int(text) if text.isdigit() and int(text) > 0 else 1
        taken = set(self.claimed)
        for service in list(self.alive):
            taken.update(topics.robots_of_service(service) or [])
        if self.started:  # under way: only a late-join slot (the tail of the cascade), in order
            free = [i for i in sorted(self.node.waiting) if i not in taken]
            if not free:
                late = self.n - self.required
                slots = f"slots {self.required + 1}..{self.n} all taken" if late else "formation.late_join is 0"
                return codec.encode({"index": None, "reason": f"the run is under way (tick {self.node.tick}) and "
                                     f"has no free late-join slot ({slots})"})
        else:
            free = [i for i in range(2, self.n + 1) if i not in taken]
        if not free:
            self.refused_claims += 1
            return codec.encode({"index": None})
        robots = [free[0]]
        while len(robots) < count and robots[-1] + 1 in free:
            robots.append(robots[-1] + 1)
        self.claimed.update(robots)
        return codec.encode({"index": robots[0], "count": len(robots)})

    def _covered(self) -> dict[str, list[int]] | None:
        """The live robot services by name and their robots if they host every robot the run
        needs at tick 0 (1..n less the formation.late_join slots) exactly once (a follower may
        run alone or in a group), else None; ServiceError on an overlap."""
        owner: dict[int, str] = {}
        for service in sorted(self.alive):
            robots = topics.robots_of_service(service) or []
            if not all(1 <= i <= self.n for i in robots):  # no robot of this run: ignored
                key = f"/alive/{service}"[:80]
                if key not in self.rejects.counts:
                    self.rejects.add(key, f"hosts robots outside 1..{self.n}", 0)
                continue
            for i in robots:
                if i in owner:
                    raise ServiceError(f"world: robot {i} is hosted by both {owner[i]} and {service}")
                owner[i] = service
        if any(i not in owner for i in range(1, self.required + 1)):
            return None
        hosts: dict[str, list[int]] = {}
        for i in sorted(owner):
            hosts.setdefault(owner[i], []).append(i)
        return hosts

    def needed(self) -> set[str]:
        """The services the run needs now: the logger and every robot host but those whose
        followers are all lost (formation.on_loss)."""
        lost = self.node.world.lost
        return {"logger"} | {host for host, robots in self.hosts.items() if not all(i in lost for i in robots)}

    def _formation(self, params: str) -> bytes:
        """A live formation command (``flowform formation --set``): checked here, applied by
        the main loop at the next tick boundary (recorded on /formation)."""
        try:
            changes = parse_setpoints(unquote(params), self.scenario.formation)
        except ValueError as exc:
            return codec.encode({"error": str(exc)})
        self.bus.inbox.put(("formation", json.dumps(changes)))
        return codec.encode({"accepted": changes})

    def read_supervisor(self) -> None:
        """--supervised: each line on stdin is a fault the launcher saw, ``<service> <what>``
        (a process killed or stopped), which the world then records and reports with the tick."""
        def read() -> None:
            for line in sys.stdin:
                text = " ".join(line.split())[:300]
                if text:
                    self.bus.inbox.put(("supervisor", text))

        threading.Thread(target=read, daemon=True).start()

    def setup(self) -> None:
        if self.args.supervised:
            self.read_supervisor()
        bus = self.bus
        text = scenario_json(self.scenario.to_dict()).encode()
        bus.serve("scenario", lambda _params: text)
        bus.serve("claim", self._claim)
        bus.serve("formation", self._formation)
        bus.subscribe(topics.robot_output("*"))
        bus.on_control("logged", lambda data: bus.inbox.put(("logged", data.decode())))
        bus.watch_liveliness()
        fpmath.warm()  # its compiled forms loaded before tick 0, not during it
        bus.declare_alive()

    def wait_for_services(self) -> None:
        # --wait-for names optional onlookers (the live viewer): awaited at the start, but
        # their leaving later does not end the run.
        needed = {"logger"} | set(self.args.wait_for)
        deadline = time.monotonic() + self.args.startup_timeout
        while not (needed <= self.alive and (hosts := self._covered()) is not None):
            item = self._next(deadline - time.monotonic())
            if item is None:
                hosted = {i for s in self.alive for i in topics.robots_of_service(s) or []}
                missing = ", ".join(sorted((needed - self.alive) | {topics.service_name(i)
                                                                    for i in range(1, self.required + 1)
                                                                    if i not in hosted}))
                hint = (f" (fewer follower replicas than --followers {self.n - 1}? set FLOWFORM_FOLLOWERS to the "
                        "follower scale)" if self.claimed else "")
                raise ServiceError(f"world: services not up within {self.args.startup_timeout:g} s: {missing}{hint}")
            self._handle_control(item, tick=0)
        if self.claimed:  # scaled replicas claim their index: wait for late ones before tick 0
            settle = time.monotonic() + CLAIM_SETTLE
            while self.refused_claims == 0 and (item := self._next(settle - time.monotonic())) is not None:
                self._handle_control(item, tick=0)
        if self.refused_claims:
            raise ServiceError(f"world: {self.refused_claims} follower replica(s) found no free robot index: the "
                               f"world runs with --followers {self.n - 1}; set FLOWFORM_FOLLOWERS to the follower "
                               "scale (refused before tick 0)")
        self.hosts = hosts
        for robots in hosts.values():
            self.bus.declare_publisher(topics.robot_input(topics.group_stream(robots)))
        self.bus.declare_publisher(topics.WORLD_LOG)
        for robots in hosts.values():  # late-join slots already hosted: in the run from tick 0
            for robot in robots:
                if robot in self.node.waiting:
                    self.node.join(robot)
        self.started = True

    def _next(self, timeout: float) -> Inbound | tuple[str, str] | None:
        try:
            return self.bus.inbox.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def _handle_control(self, item: tuple[str, str] | Inbound, tick: int) -> None:
        if isinstance(item, Inbound):
            return
        kind, value = item
        if kind == "alive":
            self.alive.add(value)
            robots = topics.robots_of_service(value) or []
            if self.started and robots and all(r in self.node.waiting for r in robots) and value not in self.hosts:
                self.hosts[value] = robots  # a late joiner: in the run from the next tick it can spawn at
                for robot in robots:
                    self.node.join(robot)
        elif kind == "gone":
            self.alive.discard(value)
            robots = self.hosts.get(value, [])
            if robots and all(r in self.node.waiting for r in robots):  # left before it joined: free the slots
                del self.hosts[value]
                self.claimed.difference_update(robots)
                self.node.unjoin(robots)
                return
            if value in self.needed():
                self._host_gone(value, "liveliness lost", tick,
                                f"world: service {value} disappeared (liveliness lost) at tick {tick}")
        elif kind == "logged":
            self._logged(value, tick)
        elif kind == "formation":
            self.node.command_formation(json.loads(value))
        elif kind == "supervisor":  # the launcher saw a process die or stop (--supervised)
            service, _, text = value.partition(" ")
            if self.hosts and service not in self.needed():
                return  # e.g. a follower already re-linked around
            where = "" if self.hosts else " (start-up)"
            self._host_gone(service, text, tick, f"{service}: {text} at tick {tick}{where}")

    def _host_gone(self, service: str, cause: str, tick: int, fault: str) -> None:
        """Robot host ``service`` is gone (``cause``), as the launcher (--supervised) or its
        liveliness token tells, whichever first: with formation.on_loss relink and a follower
        host under way, all its robots are lost in one event; otherwise ServiceError(fault)."""
        robots = self.hosts.get(service, [])
        if not (self.relinks and robots and 1 not in robots and tick > 0):
            raise ServiceError(fault)
        left = [r for r in robots if r not in self.node.world.lost]
        if left:
            self.node.lose(left, cause)

    def _logged(self, value: str, tick: int) -> None:
        """The logger's confirmation {"tick": k}: refused unless k is a tick already logged."""
        try:
            logged = codec.decode(value).get("tick")
        except MessageError as exc:
            logged, why = None, str(exc)
        else:
            why = f"tick {logged!r} not yet logged (the last is {self.logged_through})"
        if type(logged) is int and -1 <= logged <= self.logged_through:
            self.logged_tick = max(self.logged_tick, logged)
        else:
            self.rejects.add("/control/logged", why, tick)

    def run_ticks(self) -> None:
        node, bus = self.node, self.bus
        tc = self.scenario.tc
        start = time.perf_counter()
        last_progress = 0.0
        previous: dict[str, bytes] = {}  # the records of the last tick, as sent
        last_commands: tuple[Table, bytes] | None = None  # every command of the last tick, if groups need them
        while not node.done:
            k = node.tick
            if self.args.realtime:
                due = start + k * tc
                now = time.perf_counter()
                if now < due:
                    time.sleep(due - now)
                self.lateness.append(max(0.0, time.perf_counter() - due))
            messages, poses, bearings = node.start_tick_tables()
            own = [(topic, codec.encode(payload)) for topic, payload in messages]
            self._start_partial(k, own, [poses, bearings])
            current = dict(own)
            absent = node.world.lost | node.world.waiting
            singles = [robots[0] for robots in self.hosts.values() if len(robots) == 1 and robots[0] not in absent]
            current.update(self._rows_of(poses, [1]) if 1 in singles else {})
            current.update(self._rows_of(bearings, singles))
            for robots in list(self.hosts.values()):
                present = [robot for robot in robots if robot not in absent]
                if not present:
                    continue
                frame = (self._group_input(present, current, bearings, last_commands) if len(robots) > 1
                         else self._robot_input(present[0], current, previous, last_commands))
                bus.publish_frame(topics.robot_input(topics.group_stream(robots)), frame)
            self._collect_outputs(k)
            previous = dict(self.partial)
            vw, overridden, status = self._commands()
            grouped = any(len(robots) > 1 for robots in self.hosts.values())
            last_commands = self._all_commands() if grouped else None  # the groups' inputs of the next tick
            events = [(topic, codec.encode(payload)) for topic, payload in node.finish_tick_arrays(vw, overridden,
                                                                                                     status)]
            bus.publish_frame(topics.WORLD_LOG, self._log_frame(events))
            self.logged_through = k
            if self.args.progress and time.perf_counter() - last_progress > 0.25:
                last_progress = time.perf_counter()
                print(json.dumps({"tick": k, "t": k * tc, "wall": last_progress - start}), flush=True)
        self.wall = time.perf_counter() - start

    def _start_partial(self, k: int, own: list[frames.Record], tables: list[Table]) -> None:
        """Tick k's world/log frame so far: the world's own records and its tables (poses,
        bearings) as packed records."""
        encoded = [(table, frames.columns_data(table)) for table in tables if table.robots]  # may raise: nothing set
        columns = [frames.columns_record(table, data) for table, data in encoded]
        self.partial, self.partial_tick = list(own), k
        self.partial_columns = columns
        self.bearing_data = next((data for table, data in encoded if table.kind == "bearing"), None)  # groups' inputs
        self.partial_groups = []
        self.group_outputs = []  # (commands, estimates) of each group
        self.single_commands = {}

    @staticmethod
    def _rows_of(table: Table, robots: list[int]) -> dict[str, bytes]:
        """The records of ``robots``' rows of ``table`` by topic (those it has), encoded."""
        wanted = set(robots)
        if not wanted:
            return {}
        rows = [r for r, robot in enumerate(table.robots) if robot in wanted]
        return {topic: codec.encode(payload) for topic, payload in table.take(rows).records()}

    def _robot_input(self, robot: int, current: dict[str, bytes], previous: dict[str, bytes],
                     last_commands: tuple[Table, bytes] | None) -> list[frames.Record]:
        """A lone robot's input frame (nodes.input_frame), its messages one record each; the
        last command of a leader hosted in a group made from that group's table."""
        leader = self.node.leader_of(robot)
        if leader is not None and topics.cmd(leader) not in previous and last_commands is not None:
            previous = {**previous, **self._rows_of(last_commands[0], [leader])}
        return list(input_frame(robot, current, previous, self.moving, leader).items())

    def _group_input(self, present: list[int], current: dict[str, bytes], bearings: Table,
                     last_commands: tuple[Table, bytes] | None) -> list[frames.Record]:
        """A follower group's input frame: the tick's formation and its members' proximity
        records; their bearings, and their leaders' commands of the last tick, as two columns
        records (the whole tables' bytes when it has all their rows)."""
        out = [(topic, current[topic]) for topic in (topics.FORMATION, *map(lambda i: topics.topic("proximity", i),
                                                                             present)) if topic in current]
        out.append(self._rows_record(bearings, self.bearing_data, present))
        if last_commands is not None:
            out.append(self._rows_record(last_commands[0], last_commands[1],
                                         sorted({self.node.leader_of(i) for i in present})))
        return [r for r in out if r is not None]

    @staticmethod
    def _rows_record(table: Table, data: bytes, robots: list[int]) -> frames.Record | None:
        """The packed record of ``robots``' rows of ``table`` (whose packed message is
        ``data``), or None if it has none of them."""
        row_of = {robot: r for r, robot in enumerate(table.robots)}
        rows = [row_of[i] for i in robots if i in row_of]
        if not rows:
            return None
        return topics.spec_columns_topic(table.kind), \
            data if len(rows) == len(table.robots) else packed.encode(table.take(rows))

    def _commands(self) -> tuple[np.ndarray, set[int], Status]:
        """This tick's (v, omega) of every robot (zero for one not in the run), the robots whose
        safety layer acted, and the leader's status: from the lone robots' commands and the
        groups' tables."""
        vw = np.zeros((self.n, 2))
        overridden: set[int] = set()
        for robot, command in self.single_commands.items():
            vw[robot - 1] = command["v"], command["omega"]
            if command.get("safety"):
                overridden.add(robot)
        for commands, _ in self.group_outputs:
            robots, values, flagged = command_arrays(commands)
            vw[np.array(robots) - 1] = values
            overridden |= flagged
        absent = self.node.world.lost | self.node.world.waiting  # e.g. lost after its frame came: it stands
        for robot in absent:
            vw[robot - 1] = 0.0
        lead = self.single_commands.get(1, {})
        return vw, overridden - absent, Status(lead.get("status", "running"))

    def _all_commands(self) -> tuple[Table, bytes] | None:
        """This tick's commands as one table and its packed message (for the groups' inputs of
        the next tick), or None if there is none."""
        parts = [commands for commands, _ in self.group_outputs]
        if self.single_commands:
            parts.append(table_of("cmd", sorted(self.single_commands.items())))
        if not parts:
            return None
        table = concat(parts)
        return table, frames.columns_data(table)

    def _log_frame(self, events: list[tuple[str, bytes]]) -> list[frames.Record]:
        """The world/log frame of the tick in progress with ``events``: its records in canonical
        order, its poses and bearings, then each group's records as it sent them."""
        return self._canonical(self.partial + events) + self.partial_columns + self.partial_groups

    def _canonical(self, records: list[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
        rank = self.rank
        return sorted(records, key=lambda r: rank[r[0]])

    def _collect_outputs(self, k: int) -> None:
        """Wait for the output frame of tick k of every robot; check and keep its records and
        tables (the tick's partial_*).

        A frame the protocol can tell is not the robot's (services/rejects.py) is refused and
        the wait goes on; a second, different well-formed frame for tick k (or for tick k-1,
        arriving late) is a fault: one of the two is forged."""
        answered: set[int] = set()
        deadline = time.monotonic() + self.args.tick_timeout
        lost = self.node.world.lost  # grows when a follower is lost meanwhile
        due = [i for i in range(1, self.n + 1) if i not in self.node.world.waiting]  # joins wait for a tick boundary
        while any(i not in answered and i not in lost for i in due):
            item = self._next(deadline - time.monotonic())
            if item is None:
                missing = [i for i in due if i not in answered and i not in lost]
                if self.relinks and k > 0 and 1 not in missing:
                    self.node.lose(missing, f"no command within {self.args.tick_timeout:g} s")
                    break
                refused = sum(self.rejects.counts[topics.robot_output(topics.group_stream(r))]
                              for r in self.hosts.values() if set(r) & set(missing))
                note = f"; {refused} frame(s) from it refused" if refused else ""
                raise ServiceError(f"world: no command from {', '.join(topics.service_name(i) for i in missing)} "
                                   f"for tick {k} within {self.args.tick_timeout:g} s (stalled{note})")
            if not isinstance(item, Inbound):
                self._handle_control(item, k)
                continue
            robots = topics.robots_of_stream(item.topic)
            if robots is None or robots not in self.hosts.values():
                self.rejects.add(item.topic, "not an output key of this run's robots", k)
                continue
            if all(robot in lost for robot in robots):  # a stalled follower that woke up: out of the run
                continue
            framed = self._frame_tick(item, k)
            if framed is None:
                continue
            tick, split = framed
            second = tick == k - 1 or any(r in answered for r in robots)  # a tick already taken from this key
            if second and self.accepted[0 if tick == k else 1].get(item.topic) == item.data:
                self.rejects.add(item.topic, f"a copy of the frame of tick {tick} already taken", k)
                continue
            try:  # the content first: it names the field that is wrong
                checked = frames.check(split)
                if len(robots) == 1:
                    records, command = _check_records(checked, robots[0], tick, self.outputs_of[robots[0]],
                                                      self.run_id)
                else:  # its members in the run (one may still wait for a clear spawn)
                    tables = _check_group(checked, [r for r in robots if r in due], tick, self.run_id)
            except MessageError as exc:
                self.rejects.add(item.topic, str(exc), k)
                continue
            if second:
                raise ServiceError(conflict("world", item.topic, tick))
            answered.update(robots)
            self.accepted[0][item.topic] = item.data
            if len(robots) == 1:
                self.partial += [(topic, data) for topic, data, _ in records]  # forwarded as sent
                self.single_commands[robots[0]] = command
            else:
                self.group_outputs.append(tables)
                self.partial_groups += split  # its packed records, as sent
        self.accepted = ({}, self.accepted[0])

    def _frame_tick(self, item: Inbound, k: int) -> tuple[int, list[frames.Record]] | None:
        """The tick of an output frame (its first record's) and its records, or None (refused)
        unless it is a well-formed frame of tick k or k-1 (a robot never sends ahead, and the
        world holds its frame of every earlier tick)."""
        try:
            records = frames.decode(item.data)
            tick = frames.tick_of(records[0])
        except (MessageError, IndexError):
            tick = None
        if type(tick) is not int:
            try:  # the reason, named by the full check
                frames.decode_checked(item.data)
                reason = "no tick"
            except MessageError as exc:
                reason = str(exc)
            self.rejects.add(item.topic, reason, k)
            return None
        if tick not in (k, k - 1):
            self.rejects.add(item.topic, f"a frame of tick {tick} at tick {k} (stale or ahead)", k)
            return None
        return tick, records

    def finish(self, ok: bool, reason: str) -> None:
        """Wait for the logger to confirm the last tick, then shut everyone down."""
        deadline = time.monotonic() + self.args.tick_timeout
        while self.logged_tick < self.node.tick and time.monotonic() < deadline and "logger" in self.alive:
            item = self._next(min(0.1, deadline - time.monotonic()))
            if item is not None and not isinstance(item, Inbound):
                kind, value = item
                if kind == "logged":
                    self._logged(value, self.node.tick)
                elif kind == "gone":
                    self.alive.discard(value)
        self.bus.control("shutdown", {"ok": ok, "reason": reason[:500], "tick": self.logged_through})
        # Stay up until the others have left: a client that saw the world vanish before the
        # shutdown message would report a fault.
        deadline = time.monotonic() + 5.0
        while self.alive & self.needed() and time.monotonic() < deadline:
            item = self._next(min(0.1, deadline - time.monotonic()))
            if isinstance(item, tuple) and item[0] == "gone":
                self.alive.discard(item[1])

    def _await_logger(self, message: str) -> None:
        """A fault in start-up: give a logger still starting (up to LOGGER_GRACE s) the time to
        join, so that the fault is recorded as the tick-0 frame, unless it is the logger's own."""
        deadline = time.monotonic() + min(self.args.startup_timeout, LOGGER_GRACE)
        while "logger" not in self.alive and not message.startswith("logger:") and time.monotonic() < deadline:
            item = self._next(min(0.1, deadline - time.monotonic()))
            if isinstance(item, tuple) and item[0] in ("alive", "gone"):
                (self.alive.add if item[0] == "alive" else self.alive.discard)(item[1])
                if item == ("gone", "logger"):
                    return

    def fault(self, message: str) -> None:
        """Publish the fault as the last /world/log frame, then shut down.  The frame is the
        tick after the last one logged: the records that tick had so far (the world's own,
        and every robot frame accepted), and the fault event."""
        try:
            self._await_logger(message)
            tick = self.logged_through + 1
            if self.partial_tick != tick:
                self._start_partial(tick, [], [])
            topic, payload = self.node.event("error", "fault", message, tick=tick)
            self.bus.publish_frame(topics.WORLD_LOG, self._log_frame([(topic, codec.encode(payload))]))
            self.logged_through = tick
            self.finish(False, message)
        except Exception as exc:  # the run is already failing: say so, do not mask the first error
            print(f"world: could not record the fault ({type(exc).__name__}: {exc})", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m flowform_services.world", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="scenario YAML")
    parser.add_argument("--listen", default=os.environ.get("FLOWFORM_LISTEN", "tcp/127.0.0.1:7447"),
                        help="endpoint(s) to listen on (env FLOWFORM_LISTEN)")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--followers", type=int)
    parser.add_argument("--late-join", type=int, default=os.environ.get("FLOWFORM_LATE_JOIN") or None,
                        metavar="K", help="the last K followers may join after tick 0: the world starts without "
                        "them, a follower started later claims the next free slot (formation.late_join; env "
                        "FLOWFORM_LATE_JOIN)")
    parser.add_argument("--duration", type=float, help="override the scenario's time limit, s")
    parser.add_argument("--realtime", action="store_true", help="one tick per tc of wall time")
    parser.add_argument("--progress", action="store_true", help="JSON progress lines on stdout")
    parser.add_argument("--supervised", action="store_true",
                        help="read faults the launcher saw (killed or stopped processes) from stdin, one a line")
    parser.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                        help="also wait for this service before tick 0 (e.g. viewer); repeatable")
    add_bus_arguments(parser)
    add_priority_argument(parser)
    args = parser.parse_args(argv)
    install_signal_handlers()
    scheduling = apply_priority(args.rt_priority)  # before the session: its threads inherit it
    try:
        service = WorldService(args)
    except (ScenarioError, SecurityError) as exc:  # bad input, as for the flowform command
        return fail(f"world: {exc}", code=2)
    except ServiceError as exc:
        return fail(str(exc))
    try:
        service.setup()
        service.wait_for_services()
        service.run_ticks()
        outcome = service.node.outcome
        service.finish(True, outcome.message)
        late = service.lateness
        summary = {"done": outcome.status.value, "ticks": outcome.tick + 1, "wall": service.wall,
                   "max_lateness": max(late) if late else None,
                   "worst_tick": late.index(max(late)) if late else None,
                   "median_lateness": sorted(late)[len(late) // 2] if late else None,
                   "late_ticks": sum(1 for x in late if x > 0.002) if late else None,
                   # the same after the first second: the first ticks pay the services' first-time work
                   "late_ticks_after_1s": sum(1 for x in late[round(1 / service.scenario.tc):] if x > 0.002)
                   if late else None}
        summary["rejected"] = service.rejects.total
        summary["scheduling"] = scheduling
        print(json.dumps(summary), flush=True)
        service.rejects.report()
        return 0
    except (ServiceError, MessageError) as exc:  # MessageError: its own state is not finite
        message = str(exc) if isinstance(exc, ServiceError) else f"world: cannot send tick {service.node.tick}: {exc}"
        service.fault(message)
        service.rejects.report()
        return fail(message)
    except KeyboardInterrupt:
        service.fault(f"world: interrupted at tick {service.node.tick}")
        service.rejects.report()
        return fail(f"world: interrupted at tick {service.node.tick}")
    finally:
        service.bus.close()


if __name__ == "__main__":
    sys.exit(main())
