"""``flowform replay``: re-run the algorithms on a recording's inputs and compare, bit for bit.

In process (default): every node is fed what it received in the recording, tick by tick:

    world     the recorded commands of tick k          -> clock, poses, bearings, events
    leader    the recorded /robot/1/pose of tick k     -> /robot/1/cmd (and the plan at k=0)
    follower  /robot/<i>/bearing of k, /robot/<i-1>/cmd of k-1 -> /robot/<i>/cmd, estimate

and each output is compared with the recorded one, as the same JSON text (floats round-trip
exactly; a signed zero or an integer for a float is a difference).  The first difference
(earliest tick, canonical topic order) is reported.  ``check_file`` first checks by steps
(replay_steps.py), which covers most recordings at a fraction of the cost.

Over the bus (``--service leader`` or ``--service follower --index I``): the replayer plays
the world's part on a fresh Zenoh router, starts the real service process, sends it its
recorded inputs tick by tick and compares what it publishes.

A difference is explained by what it may come from (:func:`environment_note`): the entries of
the recording's ``environment`` metadata (protocol/environment.py) that differ from this
process's, or that they are the same.
"""

from __future__ import annotations

import copy
import queue
import re
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flowform.scenario import Scenario, scenario_from_dict
from flowform_cli.runner import robot_nodes
from flowform_protocol import codec, frames, topics
from flowform_protocol.environment import KEYS, PER_MACHINE, environment, numerics
from flowform_protocol.messages import Message
from flowform_protocol.nodes import FollowerGroupNode, WorldNode
from flowform_protocol.recording import (
    RawRecording,
    Recording,
    RecordingError,
    decode_recording,
    read_raw,
    scenario_json,
)


@dataclass
class Difference:
    tick: int
    topic: str
    detail: str

    def __str__(self) -> str:
        return f"first difference at tick {self.tick} on {self.topic}: {self.detail}"


def _by_tick(messages: list[dict[str, Any]]) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for m in messages:
        out[m["tick"]].append(m)
    return out


def same_message(a: Any, b: Any) -> bool:
    """Whether two messages (or lists of them) are the same bytes: equal values, and equal JSON
    (a signed zero, or an integer where a float was, is equal in value and not in bits)."""
    return a == b and codec.text(a) == codec.text(b)


def _describe(recorded: dict | None, replayed: dict | None) -> str:
    if recorded is None:
        return "replay produced a message the recording does not have"
    if replayed is None:
        return "the recording has a message the replay did not produce"
    for key in sorted(set(recorded) | set(replayed)):
        a, b = recorded.get(key, _ABSENT), replayed.get(key, _ABSENT)
        if a is _ABSENT or b is _ABSENT or not same_message({"v": a}, {"v": b}):
            return f"field '{key}': recorded {recorded.get(key)!r}, replayed {replayed.get(key)!r}"
    return "messages differ"


_ABSENT = object()


#: The message of a re-link event (WorldNode.lose): the robot(s) lost and why.
LOST = re.compile(r"robots? ([\d, ]+) lost \((.*)\) at tick \d+:")


class Checker:
    """Accumulates the earliest difference between recorded and replayed messages: equal in
    value, and with ``strict`` the same bytes too (:func:`same_message`; a tick's messages
    then cost one JSON encoding each side, which at n = 100 triples the replay's time)."""

    def __init__(self, recording: Recording, strict: bool = False) -> None:
        self.strict = strict
        # a topic with one message a tick from tick 0 (most of them) is kept as its list, indexed
        # by tick; any other by tick
        self.dense = {t: m for t, m in recording.messages.items() if [x["tick"] for x in m] == list(range(len(m)))}
        self.recorded = {t: _by_tick(m) for t, m in recording.messages.items() if t not in self.dense}
        self.moving = topics.moving_obstacles(recording.scenario)
        self.rank = topics.topic_rank(recording.n_robots, self.moving)
        self.first: Difference | None = None
        self.compared = 0

    def at(self, topic: str, tick: int) -> list[dict]:
        """The recorded messages of ``topic`` at ``tick``."""
        dense = self.dense.get(topic)
        if dense is not None:
            return dense[tick:tick + 1] if tick >= 0 else []
        return self.recorded.get(topic, {}).get(tick, [])

    def compare(self, tick: int, produced: list[Message], topics_expected: tuple[str, ...] | list[str]) -> None:
        seen: set[str] = set()
        dense = self.dense
        matched = []  # the recorded messages equal in value to those produced (as text: below)
        for topic, payload in produced:  # the usual case first: one message a topic, each as recorded
            if topic in seen:
                break
            recorded = dense.get(topic)  # (a dense topic has one message a tick)
            if recorded is not None:
                if not 0 <= tick < len(recorded) or recorded[tick] != payload:
                    break
                matched.append(recorded[tick])
            else:
                recorded = self.at(topic, tick)
                if len(recorded) != 1 or recorded[0] != payload:
                    break
                matched.append(recorded[0])
            seen.add(topic)
        else:  # the same bytes too (a signed zero, an integer for a float: named below), and
            # nothing recorded that was not produced
            same = not self.strict or codec.text(matched) == codec.text([payload for _, payload in produced])
            if same and seen.issuperset(topics_expected):
                self.compared += len(seen)
                return
            if same and not any(topic not in seen and self.at(topic, tick) for topic in topics_expected):
                self.compared += len(seen.union(topics_expected))
                return
        got: dict[str, list[dict]] = defaultdict(list)
        for topic, payload in produced:
            got[topic].append(payload)
        for topic in sorted(set(topics_expected) | set(got), key=lambda t: self.rank.get(t, 1 << 30)):
            rec = self.at(topic, tick)
            rep = got.get(topic, [])
            self.compared += 1
            for a, b in zip(rec + [None] * len(rep), rep + [None] * len(rec), strict=True):
                if a is None and b is None:
                    break
                if a is None or b is None or a != b or (self.strict and not same_message(a, b)):
                    self._found(Difference(tick, topic, _describe(a, b)))
                    return

    def recorded_one(self, topic: str, tick: int) -> dict | None:
        """The (first) recorded message of ``topic`` at ``tick``, None if none."""
        dense = self.dense.get(topic)
        if dense is not None:
            return dense[tick] if 0 <= tick < len(dense) else None
        items = self.recorded.get(topic, {}).get(tick)
        return items[0] if items else None

    def input_frame(self, robot: int, tick: int) -> dict[str, dict] | None:
        """The input frame ``robot`` got at ``tick`` (topics.inputs_of), from the recording;
        None where the recording ends before it (an every-tick input of tick k is missing)."""
        frame = {}
        routes = topics.inputs_of(robot, self.moving)
        bearing = self.recorded_one(topics.bearing(robot), tick) if robot >= 2 else None
        if bearing is not None and "leader" in bearing:  # re-linked: its new leader's command
            routes = tuple((topics.cmd(bearing["leader"]) if t == topics.cmd(robot - 1) else t, o) for t, o in routes)
        for topic, offset in routes:
            message = self.recorded_one(topic, tick + offset)
            if message is not None:
                frame[topic] = message
            elif offset == 0 and topics.every_tick(topic):
                return None
        return frame

    def _found(self, diff: Difference) -> None:
        if self.first is None or (diff.tick, self.rank.get(diff.topic, 0)) < (
                self.first.tick, self.rank.get(self.first.topic, 0)):
            self.first = diff


def recorded_scenario(recording: Recording | RawRecording) -> dict[str, Any]:
    """The embedded scenario as it ran: a recording made before ``estimator.implementation``
    existed ran every filter through filterpy."""
    data = copy.deepcopy(recording.scenario)
    estimator = data.get("estimator")
    if isinstance(estimator, dict) and "implementation" not in estimator:
        estimator["implementation"] = "filterpy"
    return data


#: The environment entries that describe the machine and its libraries (``numerics`` is the run's).
MACHINE_KEYS = ("platform", *(key for key in KEYS if key not in ("platform", "numerics")))


def _shown(value: str) -> str:
    """A metadata value for a one-line message: whitespace collapsed, clipped."""
    text = " ".join(str(value).split()) or '""'
    return text if len(text) <= 40 else text[:37] + "..."


def describe_environment(env: dict[str, str], keys: tuple[str, ...] | list[str] | None = None) -> str:
    """``Linux-x86_64, flowform 0.1.0, python 3.11, numpy 2.4.6, ...``: the ``keys`` of ``env``
    it has (default: the machine's, then numerics, then any other), the platform by its value."""
    if keys is None:
        keys = [*MACHINE_KEYS, "numerics", *sorted(set(env) - set(KEYS))]
    return ", ".join(_shown(env[k]) if k == "platform" else f"{_shown(k)} {_shown(env[k])}" for k in keys if k in env)


def _with(env: dict[str, str], keys: list[str]) -> str:
    """``on Darwin-arm64 with numpy 2.3.1`` (either part only if it is among ``keys``)."""
    versions = describe_environment(env, [k for k in keys if k != "platform"])
    where = f"on {_shown(env['platform'])}" if "platform" in keys else ""
    return " ".join(part for part in (where, f"with {versions}" if versions else "") if part)


def environment_note(recording: Recording | RawRecording) -> str:
    """What a difference may come from, one line: the recording's environment entries that
    differ from this process's (``recorded with numpy 2.3.1 (this machine: numpy 2.4.6)``), or
    that they are the same; that a per-machine recording's numerics depend on the CPU; for a
    recording made before the record, that it has none."""
    recorded = recording.environment
    scenario = recorded_scenario(recording)
    here = environment(scenario)
    per_machine = recorded.get("numerics", numerics(scenario)) == PER_MACHINE
    parts = []
    if not recorded:
        parts.append("recorded before flowform named its environment")
    else:
        differ = [k for k in MACHINE_KEYS if k in recorded and recorded[k] != here[k]]
        missing = [k for k in MACHINE_KEYS if k not in recorded]
        if differ:
            parts.append(f"recorded {_with(recorded, differ)} (this machine: {describe_environment(here, differ)})")
        elif not missing:
            parts.append(f"same versions and platform as the recording ({describe_environment(here, MACHINE_KEYS)})")
        if missing:
            parts.append(f"its environment record lacks {', '.join(missing)} (this machine: "
                         f"{describe_environment(here, missing)})")
    if per_machine:
        parts.append("its numerics depend on the CPU (filterpy estimator)")
    return "; ".join(parts)


def _embedded(recording: Recording | RawRecording) -> Scenario:
    """The recording's embedded scenario as it ran (:func:`recorded_scenario`), validated."""
    return scenario_from_dict(recorded_scenario(recording), f"{recording.path} (embedded scenario)")


def check_in_process(recording: Recording, strict: bool = True,
                     scenario: Scenario | None = None) -> tuple[Difference | None, int]:
    """Replay every node; returns (first difference or None, number of comparisons).  Messages
    are compared by their bytes (``strict``: a signed zero is not zero, an integer not its
    float), or only by value (Checker).  ``scenario``: the embedded one, if already made."""
    scenario = scenario or _embedded(recording)
    run_id, n, ticks = recording.run_id, recording.n_robots, recording.ticks
    checker = Checker(recording, strict)

    # world: commands in, observations and events out
    world = WorldNode(scenario, run_id)
    relinks: dict[int, list[tuple[list[int], str]]] = defaultdict(list)
    joins: dict[int, list[int]] = defaultdict(list)
    for event in recording.messages.get(topics.EVENTS, []):
        match = LOST.match(event["message"]) if event["kind"] == "relink" else None
        if match:
            relinks[event["tick"]].append(([int(x) for x in match.group(1).split(",")], match.group(2)))
        if event["kind"] == "join" and "follower" in event:
            joins[event["tick"]].append(event["follower"])
    for k in range(ticks):
        for robot in joins.get(k, []):  # late joiners that entered at this tick boundary
            world.join(robot)
        produced = world.start_tick()
        for robots, cause in relinks.get(k, []):  # followers the world lost during this tick
            world.lose(robots, cause)
        commands = {i: checker.recorded_one(topics.cmd(i), k) for i in range(1, n + 1)}
        absent = world.world.lost | world.world.waiting
        commands = {i: c for i, c in commands.items() if not (c is None and i in absent)}
        if any(c is None for c in commands.values()):
            checker.compare(k, produced, [t for t, _ in produced])
            break  # a truncated last tick: nothing to integrate
        produced += world.finish_tick(commands)  # type: ignore[arg-type]
        checker.compare(k, produced, topics.world_outputs(n, checker.moving))
        if world.done:
            break

    # robots: each fed the input frames the world sent it, as recorded; the followers as one
    # group (their filters in one batch, as the runner steps them); a lost follower stops where
    # it died (during tick k: its output never reached the world)
    lost_at = {robot: k for k, items in relinks.items() for robots, _ in items for robot in robots}

    def dead(robot: int, k: int) -> bool:
        return k >= lost_at.get(robot, ticks) and checker.recorded_one(topics.cmd(robot), k) is None

    for node in robot_nodes(scenario, run_id):
        if not isinstance(node, FollowerGroupNode):
            for k in range(ticks):
                inputs = checker.input_frame(node.robot, k)
                if inputs is None:
                    break
                checker.compare(k, node.on_inputs(inputs), topics.expected_outputs(node.robot, k))
            continue
        for k in range(ticks):
            frames_k = [None if dead(i, k) else checker.input_frame(i, k) for i in node.robots]
            if all(f is None for f in frames_k):
                break  # the recording ends here (a truncated last tick), or every follower is lost
            for i, out in zip(node.robots, node.on_frames(frames_k), strict=True):  # type: ignore[arg-type]
                if out is not None:
                    checker.compare(k, out, topics.expected_outputs(i, k))
    return checker.first, checker.compared


def check_file(path: str | Path) -> tuple[Difference | None, int, Recording | RawRecording, str]:
    """``flowform replay --check`` in process of the recording at ``path``: by steps
    (replay_steps.py: every tick from the recorded tick before it, all at once) where that
    covers the recording and it matches; otherwise tick by tick (:func:`check_in_process`),
    which names the first difference.  Returns (first difference or None, topic-ticks
    compared, the recording read, how it was checked: "by steps" or "tick by tick (why)").
    RecordingError (one line) for a file that is not one."""
    from flowform_cli.replay_steps import check_steps

    raw = read_raw(path)
    scenario = _embedded(raw)
    steps = check_steps(raw, scenario)
    if steps.matched:
        return None, steps.compared, raw, "by steps"
    recording = decode_recording(raw)
    if recording.unreadable:
        raise RecordingError(f"{path}: {recording.unreadable}: a replay has nothing to compare from there on")
    diff, compared = check_in_process(recording, scenario=scenario)
    if steps.matched is None:
        how = f"tick by tick (not covered by steps: {steps.why})"
    elif diff is None:  # the same messages, written otherwise than this code writes them
        how = f"tick by tick (the messages match; by steps their bytes differ: {steps.why})"
    else:
        how = "tick by tick"
    return diff, compared, recording, how


def _next(bus: Any, timeout: float, what: str) -> Any:
    try:
        return bus.inbox.get(timeout=max(0.01, timeout))
    except queue.Empty:
        raise RuntimeError(f"{what} within {timeout:g} s") from None


def check_service(recording: Recording, service: str, index: int | None, timeout: float = 10.0
                  ) -> tuple[Difference | None, int]:
    """Replay one service's recorded inputs to the real process over Zenoh."""
    from flowform_cli.cosim import free_port
    from flowform_services.bus import Bus, Inbound

    n = recording.n_robots
    if service == "follower":
        if index is None or not 2 <= index <= n:
            raise ValueError(f"--index must be in 2..{n} for --service follower")
        robot, extra = index, ["--index", str(index)]
    elif service == "leader":
        robot, extra = 1, []
    else:
        raise ValueError(f"--service must be 'leader' or 'follower', got '{service}'")
    name, module = topics.service_name(robot), f"flowform_services.{service}"
    run_id = recording.run_id
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus.open_router("replay", run_id, endpoint)
    checker = Checker(recording)
    proc = None
    try:
        text = scenario_json(recorded_scenario(recording)).encode()
        bus.serve("scenario", lambda _p: text)
        bus.subscribe(topics.robot_output(robot))
        bus.watch_liveliness()
        proc = subprocess.Popen([sys.executable, "-m", module, "--connect", endpoint, "--run-id", run_id,
                                 "--tick-timeout", str(timeout), *extra],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout
        while _next(bus, deadline - time.monotonic(), f"{name} did not come up") != ("alive", name):
            pass
        bearings = recording.messages.get(topics.bearing(robot), [])
        first = bearings[0]["tick"] if robot >= 2 and bearings else 0  # a late joiner's first input
        for k in range(first, recording.ticks):
            # the input frame the world sent: recorded messages, re-encoded (the codec's
            # encoding is canonical, so these are the recorded bytes)
            inputs = checker.input_frame(robot, k)
            if inputs is None:
                break  # the recording ends here
            bus.publish_frame(topics.robot_input(robot), [(t, codec.encode(m)) for t, m in inputs.items()])
            while True:
                item = _next(bus, timeout, f"no output from {name} for tick {k}")
                if isinstance(item, Inbound):
                    break
                if item == ("gone", name):
                    raise RuntimeError(f"{name} exited during the replay at tick {k}")
            produced: list[Message] = [(topic, codec.decode(data)) for topic, data in frames.decode(item.data)]
            checker.compare(k, produced, topics.expected_outputs(robot, k))
            if checker.first is not None:
                break
        bus.control("shutdown", {"ok": True, "reason": "replay finished", "tick": recording.ticks})
        proc.wait(timeout=timeout)
        return checker.first, checker.compared
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        bus.close()
