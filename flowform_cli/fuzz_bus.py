"""The fuzz harness's bus path: a rogue Zenoh session in a running run.

A real run (one process per service, loopback) is started; a rogue client session joins it,
listens to every key of the run, and sends seeded garbage and mutated copies of what it
heard on every key: each robot's output and input keys, ``world/log``, ``control/shutdown``,
``control/logged``, keys no robot of the run has, and it answers ``control/scenario`` and
``control/claim`` with garbage.  Every frame it sends is one the protocol can tell is not a
participant's (services/rejects.py): it does not decode, breaks a schema, holds NaN or an
infinite or huge number, is of another run, names a foreign topic or key, is of a stale tick,
or is an exact copy of a frame already taken.  The verdict: no traceback in any service,
every line one line, the run ends as a clean one, and its recording equals the in-process
recording byte for byte.

What it does not send, since no unauthenticated protocol can tell it from the real thing: a
well-formed frame of the tick in progress that differs from the sender's (a forgery that
arrives first is taken; when the real one follows, the run ends with a fault naming both).
"""

from __future__ import annotations

import json
import random
import re
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flowform.scenario import Scenario, load_scenario
from flowform_cli.cosim import CosimResult, free_port, run_cosim, service_commands
from flowform_cli.runner import run_in_process
from flowform_protocol import columns, packed, topics
from flowform_protocol import frames as framing
from flowform_protocol.codec import MessageError
from flowform_services.bus import Bus, Inbound

_TICK = re.compile(rb'"tick":(\d+)')
_NUMBER = re.compile(rb'(?<=[:,\[])-?\d+(?:\.\d+)?(?:e-?\d+)?(?=[,\]}])')
_RUN_ID = re.compile(rb'"run_id":"[^"]*"')


@dataclass
class BusOutcome:
    result: CosimResult
    same_bytes: bool
    sent: dict[str, int] = field(default_factory=dict)  # frames sent, by kind of mutation
    keys: set[str] = field(default_factory=set)
    tracebacks: list[str] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)  # per service, from its last lines

    @property
    def ok(self) -> bool:
        return self.result.ok and self.same_bytes and not self.tracebacks


class Rogue:
    """A foreign client session: hears every key of the run, sends mutated frames."""

    def __init__(self, run_id: str, endpoint: str, rng: random.Random, n_robots: int) -> None:
        self.bus = Bus.open_client("rogue", run_id, endpoint, 20.0)
        self.rng = rng
        self.n = n_robots
        self.heard: dict[str, list[bytes]] = {}
        self.tick = -1  # the latest tick heard on world/log
        self.sent: dict[str, int] = {}
        self.keys: set[str] = set()
        self.mine: set[bytes] = set()  # what it sent (its own session hears it too)
        self.bus.subscribe("/**")
        garbage = [b"", b"\xff\xfe", b"[]", b'{"index": 2, "count": 1', b"null", b"not json"]
        for name in ("claim", "scenario"):  # a second, foreign answer on the world's queryables
            self.bus.serve(name, lambda _params: rng.choice(garbage))

    def listen(self) -> None:
        """Take in what arrived (the inbox of the rogue's own session)."""
        while not self.bus.inbox.empty():
            item = self.bus.inbox.get_nowait()
            if not isinstance(item, Inbound) or item.data in self.mine:
                continue
            self.heard.setdefault(item.topic, []).append(item.data)
            if item.topic == topics.WORLD_LOG:
                found = _TICK.search(item.data)
                if found:
                    self.tick = max(self.tick, int(found.group(1)))

    def _old(self, key: str) -> bytes | None:
        """A frame heard on ``key`` at least 20 ticks ago (its ticks are stale now)."""
        frames = [f for f in self.heard.get(key, []) if self._ticks(f) and max(self._ticks(f)) < self.tick - 20]
        return self.rng.choice(frames) if frames else None

    @staticmethod
    def _ticks(frame: bytes) -> list[int]:
        """The ticks the frame's records say (JSON and packed); those of the JSON text if the
        frame does not decode (a mutated one)."""
        try:
            ticks = [framing.tick_of(record) for record in framing.decode(frame)]
        except MessageError:
            return [int(t) for t in _TICK.findall(frame)]
        return [t for t in ticks if t is not None]

    def _stale(self, frame: bytes) -> bool:
        """Whether every tick in the frame is far behind the run (a mutation never made one
        current: then the frame could be a real one)."""
        ticks = self._ticks(frame)
        return bool(ticks) and max(ticks) < self.tick - 5

    def mutation(self) -> tuple[str, str, bytes] | None:
        """(kind, key, frame) of one rejectable frame, or None if there is nothing to base it on."""
        rng = self.rng
        data_keys = ([topics.robot_output(i) for i in range(1, self.n + 1)]
                     + [topics.robot_input(i) for i in range(1, self.n + 1)] + [topics.WORLD_LOG]
                     + sorted(k for k in self.heard if "-" in k and k.startswith(("/robot/", "/world/to/"))))
        key = rng.choice(data_keys)
        latest = (self.heard.get(key) or [None])[-1]
        kind = rng.choice(["random", "truncated", "replay", "stale-flip", "non-finite", "huge", "wrong-type",
                           "other-run", "foreign-topic", "foreign-key", "shutdown", "logged", "copy", "columns"])
        if kind == "random":
            return kind, key, rng.randbytes(rng.randint(0, 300))
        if kind == "foreign-key":
            base = latest or b"x\n"
            return kind, rng.choice(["/robot/99/out", "/robot/x/out", "/robot/2-99/out", "/world/to/99",
                                     "/robot/0/out"]), base
        if kind == "shutdown":
            payload = rng.choice([b"not json", b"{}", b'{"ok": true}', b'{"ok": "yes", "reason": "", "tick": 1}',
                                  json.dumps({"ok": True, "reason": "forged", "tick": max(0, self.tick - 30)}).encode(),
                                  b'{"ok": false, "reason": "x", "tick": -5}'])
            return kind, "/control/shutdown", payload
        if kind == "logged":
            payload = rng.choice([b"garbage", b"{}", b'{"tick": "last"}', b'{"tick": 1000000000}', b"[1]",
                                  b'{"tick": 1e999}'])
            return kind, "/control/logged", payload
        if latest is None:
            return None
        if kind == "copy":  # the latest frame again, byte for byte: a duplicate
            return kind, key, latest
        if kind == "truncated":  # never at a record's end: that would be a whole, shorter frame
            try:
                ends = {end for _, _, _, end in packed._offsets(latest)}
            except MessageError:
                ends = set()
            cut = rng.randint(0, max(0, len(latest) - 2))
            while cut > 0 and cut in ends:
                cut -= 1
            return kind, key, latest[:cut]
        if kind == "replay":
            old = self._old(key)
            return (kind, key, old) if old else None
        if kind == "stale-flip":
            old = self._old(key)
            if old is None:
                return None
            data = bytearray(old)
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            data = bytes(data)
            return (kind, key, data) if self._stale(data) or not self._ticks(data) else None
        if kind in ("non-finite", "huge", "wrong-type"):  # a number of one JSON record, the frame re-encoded
            new = {"non-finite": rng.choice([b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e400"]),
                   "huge": rng.choice([b"1e300", b"9" * 30, b"-1e20"]),
                   "wrong-type": rng.choice([b'"x"', b"null", b"true", b"[]", b"{}"])}[kind]

            def change(data: bytes) -> bytes | None:
                numbers = [m for m in _NUMBER.finditer(data) if not data[:m.start()].endswith(b'"tick":')]
                if not numbers:
                    return None
                m = rng.choice(numbers)
                return data[:m.start()] + new + data[m.end():]
            frame = self._json_mutation(latest, change)
            return (kind, key, frame) if frame is not None else None
        if kind == "columns":  # a packed record (a group's, world/log's) made one a participant never sends
            return self._columns_mutation(key, latest)
        if kind == "other-run":  # every record's run id, JSON or packed, the frame re-encoded
            try:
                records = framing.decode(latest)
                for j, (topic, data) in enumerate(records):
                    if topic in topics.COLUMNS:
                        table = packed.decode_table(data, topics.COLUMNS[topic], range(1, 1 << 31))
                        records[j] = topic, packed.encode(columns.Table(
                            table.kind, table.robots, {**table.common, "run_id": "someone-else"}, table.fields,
                            table.optional))
                    else:
                        records[j] = topic, _RUN_ID.sub(b'"run_id":"someone-else"', data)
            except MessageError:
                return None
            return kind, key, framing.encode(records)
        if kind == "foreign-topic":  # a record of robot j on robot i's key
            i = rng.randint(1, self.n)
            j = rng.choice([r for r in range(1, self.n + 1) if r != i] or [i])
            theirs = (self.heard.get(topics.robot_output(j)) or [None])[-1]
            if theirs is None:
                return None
            return kind, topics.robot_output(i), theirs
        return None

    def _json_mutation(self, latest: bytes, change: Any) -> bytes | None:
        """The frame with ``change`` applied to one of its JSON records (None if it has none, or
        ``change`` finds nothing to change)."""
        try:
            records = framing.decode(latest)
        except MessageError:
            return None
        spots = [j for j, (topic, _) in enumerate(records) if topic not in topics.COLUMNS]
        if not spots:
            return None
        j = self.rng.choice(spots)
        data = change(records[j][1])
        if data is None:
            return None
        records[j] = records[j][0], data
        return framing.encode(records)

    def _columns_mutation(self, key: str, latest: bytes) -> tuple[str, str, bytes] | None:
        """The frame with one of its packed records given twice, or with a float beyond the
        wire's limit, a float field one value longer than the robots, or a robot the run has not."""
        try:
            records = framing.decode(latest)
        except MessageError:
            return None
        spots = [j for j, (topic, _) in enumerate(records) if topic in topics.COLUMNS]
        if not spots:
            return None
        j = self.rng.choice(spots)
        topic, data = records[j]
        table = packed.decode_table(data, topics.COLUMNS[topic], range(1, 1 << 31))
        how = self.rng.choice(["twice", "huge", "long", "foreign-robot"])
        if how == "twice":
            records.insert(j, records[j])
        elif how == "huge":
            name, values = table.fields[0]
            values = values.copy()
            values.flat[self.rng.randrange(values.size)] = self.rng.choice([1e300, -1e17])
            records[j] = framing.columns_record(columns.Table(table.kind, table.robots, table.common,
                                                             [(name, values)] + table.fields[1:], table.optional))
        elif how == "long":  # one more double in the first float field (a repeated field's parts concatenate)
            number = next(f.number for f in packed.fields_of(table.kind) if f.name == table.fields[0][0])
            records[j] = topic, data + packed.length_delimited(number, struct.pack("<d", 0.5))
        else:
            extra = columns.Table(table.kind, [self.n + 7], table.common,
                                  [(name, v[:1] if not isinstance(v, dict) else {}) for name, v in table.fields],
                                  table.optional)
            records[j] = framing.columns_record(columns.concat([table, extra]))
        return f"columns-{how}", key, framing.encode(records)

    def send(self, count: int, done: threading.Event, start_tick: int = 30) -> None:
        """Once the run is past ``start_tick``, send ``count`` rejectable frames, a few ms apart."""
        while self.tick < start_tick and not done.is_set():
            self.listen()
            time.sleep(0.01)
        sent = 0
        while sent < count and not done.is_set():
            self.listen()
            made = self.mutation()
            if made is None:
                time.sleep(0.002)
                continue
            kind, key, data = made
            self.mine.add(data)
            self.bus.publish(key, data)
            self.sent[kind] = self.sent.get(kind, 0) + 1
            self.keys.add(key)
            sent += 1
            time.sleep(self.rng.uniform(0.0, 0.006))

    def close(self) -> None:
        self.bus.close()


def fuzz_bus_run(seed: int, work: Path, frames: int = 300, duration: float = 3.0,
                 scenario: Scenario | None = None, groups: int | None = None) -> BusOutcome:
    """One run under a rogue that sends ``frames`` rejectable frames (seeded by ``seed``);
    ``groups``: the followers in that many processes (packed records on their keys)."""
    scenario = scenario or load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml")
    scenario = scenario.with_overrides(duration=duration)
    work.mkdir(parents=True, exist_ok=True)
    path = work / "bus-scenario.json"
    path.write_text(json.dumps(scenario.to_dict()))
    run_id = f"rogue-{seed}"
    clean, out = work / "clean.mcap", work / "rogue.mcap"
    for f in (clean, out):
        f.unlink(missing_ok=True)
    run_in_process(scenario, clean, run_id)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    commands = service_commands(path, scenario, out, run_id, endpoint, None, None, False, 10.0, groups=groups)
    holder: dict[str, CosimResult] = {}
    thread = threading.Thread(target=lambda: holder.update(r=run_cosim(commands, stall=10.0)))
    thread.start()
    done = threading.Event()
    rogue = None
    try:
        deadline = time.monotonic() + 30
        while rogue is None and time.monotonic() < deadline and thread.is_alive():
            try:
                rogue = Rogue(run_id, endpoint, random.Random(seed), scenario.n_robots)
            except Exception:  # the world is not listening yet
                time.sleep(0.1)
        if rogue is not None:
            sender = threading.Thread(target=rogue.send, args=(frames, done), daemon=True)
            sender.start()
        thread.join()
    finally:
        done.set()
        if rogue is not None:
            rogue.close()
        thread.join()
    result = holder["r"]
    tracebacks = [f"{name}: {text[:300]}" for name, text in result.stderr.items() if "Traceback" in text]
    rejected = {}
    for name, text in result.stderr.items():
        found = re.search(r"rejected (\d+) foreign or malformed", text)
        if found:
            rejected[name] = int(found.group(1))
    same = out.exists() and out.read_bytes() == clean.read_bytes()
    return BusOutcome(result, same, dict(rogue.sent) if rogue else {}, set(rogue.keys) if rogue else set(),
                      tracebacks, rejected)
