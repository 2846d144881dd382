"""Recordings: one run in one MCAP file.

Layout (deterministic: the same messages give the same bytes)
    header      profile "", library "flowform"
    schemas     one per message kind the run has channels of: encoding ``jsonschema`` (the files in
                protocol/schemas), or ``protobuf`` (a FileDescriptorSet) for the packed kinds and
                the scene's Foxglove messages
    channels    registered in canonical order (topics.recorded_channels): one per topic, encoding
                ``json``, except the every-tick per-robot kinds (spec.in_columns: poses, bearings,
                commands, estimates, moving obstacles), one channel each (``/robot/*/pose``), encoding
                ``protobuf``: one message per tick holding every robot's (protocol/packed.py);
                then the scene in Foxglove's schemas (protocol/scene.py), derived from those
    metadata    ``scenario`` {"json": normalised scenario}, ``run`` {"run_id", "n_robots", "tc"},
                ``environment`` {"flowform", "python", "numpy", "numba", "filterpy", "mcap",
                "platform", "numerics"}: what the numbers depend on (protocol/environment.py;
                a recording made before it has none, and reads as before)
    attachment  ``scenario.json`` (the same JSON, for tools that read attachments)
    messages    tick by tick in canonical order; log_time = publish_time = sim time in ns
                (tick * round(tc * 1e9)), sequence = tick; zstd chunks, closed and flushed to
                disk every second of sim time, so a killed run keeps everything up to the
                last whole second.
    summary     chunk, message, attachment and metadata indexes, statistics

Reading gives every message by its topic (``/robot/5/pose``) whichever way it was stored, so
recordings made before the packed messages (``flowform.columns``, protocol/columns.py) or
before columns (one JSON channel per topic) read as before; the scene is not read back.  Reading uses the
sequential stream reader, so a truncated file (no summary) yields every
complete chunk and is flagged ``truncated``; it checks every CRC (chunks, and the data
section of a complete file), so changed bytes are refused rather than read.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC
from mcap.writer import CompressionType, IndexType, Writer
from zstandard import ZstdError

from flowform import limits
from flowform.scenario import ScenarioError, scenario_from_dict
from flowform_protocol import codec, columns, frames, packed, scene, topics
from flowform_protocol.environment import environment as process_environment
from flowform_protocol.spec import TABLE, robots_of

LIBRARY = "flowform"
#: bytes: a chunk closes at this size or every second of sim time, whichever comes first; small
#: enough that compressing one (about 1.7 ms) is no spike in a 100-robot run's tick (4 MiB: 10 ms
#: once a second), for 0.3 % more bytes
CHUNK_SIZE = 256 * 1024
#: Every index MCAP has, the per-message ones included: the indexed readers of other tools
#: (@mcap/core's McapIndexedReader, which Foxglove and Lichtblick open files with) refuse a
#: chunk index without them.  16 uncompressed bytes a message; with a kind's robots in one
#: message a tick (columns), a few hundred bytes a second.
INDEX_TYPES = IndexType.ALL
#: The message encoding of a channel stored in columns by recordings made before the packed
#: messages (protocol/columns.py); still read.
COLUMNS_ENCODING = "flowform.columns"
#: The message encodings a recording's channels may have.
ENCODINGS = (codec.MESSAGE_ENCODING, packed.ENCODING, COLUMNS_ENCODING)


class LiveSink(Protocol):
    """Where a recording's messages go as they are written, besides the file (the live Foxglove
    server, services/foxglove_live.py): every channel as registered, every message as added."""

    def channel(self, topic: str, message_encoding: str, schema_name: str, schema_encoding: str,
                schema_data: bytes) -> Any: ...

    def log(self, channel: Any, data: bytes, log_time: int) -> None: ...

    def time(self, log_time: int) -> None: ...

    def start(self) -> None: ...


class _Tee:
    """An mcap Writer whose schemas, channels and messages also go to a live sink."""

    def __init__(self, writer: Writer, live: LiveSink) -> None:
        self.writer, self.live = writer, live
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, Any] = {}

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = self.writer.register_schema(name, encoding, data)
        self.schemas[schema_id] = (name, encoding, data)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel_id = self.writer.register_channel(topic, message_encoding, schema_id)
        self.channels[channel_id] = self.live.channel(topic, message_encoding, *self.schemas[schema_id])
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        self.writer.add_message(channel_id, log_time, data, publish_time, sequence)
        self.live.log(self.channels[channel_id], data, log_time)

    def __getattr__(self, name: str) -> Any:  # start, add_metadata, flush, finish, ...
        return getattr(self.writer, name)


def scenario_json(scenario_dict: dict[str, Any]) -> str:
    """Canonical JSON of a normalised scenario (sorted keys, compact)."""
    return json.dumps(scenario_dict, sort_keys=True, separators=(",", ":"))


class RecordingWriter:
    """Writes one run; give it each tick's messages in any order with :meth:`write_tick`."""

    def __init__(self, path: str | Path, scenario_dict: dict[str, Any], run_id: str,
                 environment: dict[str, str] | None = None, live: LiveSink | None = None) -> None:
        """``environment``: the ``environment`` metadata to write (a copy of a recording keeps
        its own); default this process's (protocol/environment.py).  ``live``: where every
        channel and message also goes as written (the live Foxglove server)."""
        self.path = Path(path)
        self.n = 1 + len(scenario_dict["formation"]["followers"])
        tc = scenario_dict["tc"]
        self.tick_ns = round(tc * 1e9)
        self.flush_every = max(1, round(1.0 / tc))
        moving = topics.moving_obstacles(scenario_dict)
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        # enable_data_crcs: the data section's CRC covers the metadata too, which no chunk CRC does
        self._writer: Any = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                                   index_types=INDEX_TYPES, enable_data_crcs=True)
        self.live = live
        if live is not None:
            self._writer = _Tee(self._writer, live)
        self._writer.start(profile="", library=LIBRARY)
        channels = topics.recorded_channels(self.n, moving)
        used = {kind for _, kind, _ in channels}  # a schema per kind this run has channels of
        columns_kinds = {kind for _, kind, in_columns in channels if in_columns}
        schema_ids = {kind: self._writer.register_schema(packed.schema_name(kind), packed.ENCODING,
                                                         packed.file_descriptor_set()) if kind in columns_kinds
                      else self._writer.register_schema(f"flowform.{kind}", codec.SCHEMA_ENCODING,
                                                        codec.schema_bytes(kind))
                      for kind in topics.KINDS if kind in used}
        encoding = {True: packed.ENCODING, False: codec.MESSAGE_ENCODING}
        self.channels = {name: self._writer.register_channel(name, encoding[in_columns], schema_ids[kind])
                         for name, kind, in_columns in channels}
        self.kind_of = {self.channels[name]: kind for name, kind, _ in channels}
        # the topic of every message -> (its channel, its index if the channel holds columns, else None)
        self.packed = {self.channels[name] for name, _, in_columns in channels if in_columns}
        # the indices each columns channel holds (a packed record of others is refused)
        self.indices = {self.channels[topics.spec_columns_topic(kind)]: set() for _, kind, in_columns in channels
                        if in_columns}
        self.route: dict[str, tuple[int, int | None]] = {}
        for name, kind in topics.channel_topics(self.n, moving):
            where = topics.spec_columns_topic(kind)
            self.route[name] = (self.channels[where], topics.robot_of(name)) if where else (self.channels[name], None)
            if where:
                self.indices[self.channels[where]].add(topics.robot_of(name))
        self.pose_channel = self.channels[topics.spec_columns_topic("pose")]
        self.plan_channel = self.channels.get(topics.PLAN)
        self.obstacle_channel = self.channels.get(topics.spec_columns_topic("obstacle_pose"))
        self.bearing_channel = self.channels.get(topics.BEARINGS)
        self.estimate_channel = self.channels.get(topics.ESTIMATES)
        self.formation_channel = self.channels.get(topics.FORMATION)
        self.scene = scene.SceneWriter(self._writer, scenario_dict, self.tick_ns)
        text = scenario_json(scenario_dict)
        self._writer.add_metadata("scenario", {"json": text})
        self._writer.add_metadata("run", {"run_id": run_id, "n_robots": str(self.n), "tc": repr(tc)})
        self.environment = process_environment(scenario_dict) if environment is None else dict(environment)
        self._writer.add_metadata("environment", self.environment)
        self._writer.add_attachment(0, 0, "scenario.json", "application/json", text.encode())
        self._writer.flush()
        if live is not None:
            live.start()  # every channel registered: serve them
        self.ticks_written = 0
        self.closed = False

    def write_tick(self, tick: int, messages: list[tuple[str, dict[str, Any]]],
                   packed: dict[str, bytes] | None = None) -> None:
        """Write one tick's messages in canonical order (events keep their relative order).
        ``packed``: columns channels (their topic, e.g. ``/robot/*/pose``) whose message of the
        tick is already made (columns.Table.encode); none of ``messages`` may be of those."""
        buckets: dict[int, Any] = defaultdict(list)
        route = self.route
        for topic, payload in messages:
            channel, index = route[topic]
            buckets[channel].append((index, payload) if index is not None else codec.encode(payload))
        for topic, data in (packed or {}).items():
            channel = self.channels.get(topic)
            if channel not in self.packed or buckets.get(channel):
                raise ValueError(f"{topic}: not a columns channel, or also given as messages")
            buckets[channel] = data
        self._write(tick, buckets)

    def write_encoded(self, tick: int, messages: list[frames.Checked]) -> None:
        """As :meth:`write_tick` for messages already encoded and decoded (the logger's bus
        samples, frames.Checked): the JSON channels get the bytes as received, and so does a
        columns channel given as one packed record.  A columns channel given in parts (several
        packed records, or records too: the groups' and the lone robots' commands) gets the
        packed message of all of them.  ValueError for a message of a channel the run does
        not have (a robot it has not); nothing is written then."""
        why = self.refusal(messages)
        if why is not None:
            raise ValueError(why)
        buckets: dict[int, Any] = defaultdict(list)
        route = self.route
        parts: dict[int, list[tuple[bytes, columns.Table]]] = defaultdict(list)
        for topic, data, payload in messages:
            if isinstance(payload, columns.Table):
                parts[self.channels[topic]].append((data, payload))
                continue
            channel, index = route[topic]
            buckets[channel].append((index, payload) if index is not None else data)
        for channel, given in parts.items():
            rows = buckets.pop(channel, [])
            if len(given) == 1 and not rows:
                buckets[channel] = given[0][0]  # as received
                continue
            tables = [table for _, table in given]
            if rows:
                tables.append(columns.table_of(tables[0].kind, sorted(rows, key=lambda row: row[0])))
            try:
                buckets[channel] = packed.encode(columns.concat(tables))
            except ValueError as exc:  # a field a float in one part and not in another
                raise ValueError(f"{topics.spec_columns_topic(tables[0].kind)}: {exc}") from None
        self._write(tick, buckets)

    def refusal(self, messages: list[frames.Checked]) -> str | None:
        """Why :meth:`write_encoded` would refuse these messages (one of a channel the run does
        not have, a packed record of a robot it has not), or None."""
        for topic, _, payload in messages:
            if isinstance(payload, columns.Table):
                channel = self.channels.get(topic)
                if channel not in self.packed or not set(payload.robots) <= self.indices[channel]:
                    return f"{topic}: not a columns channel of this run, or a robot it has not"
            elif topic not in self.route:
                return f"{topic}: not a channel of this run"
        return None

    def _write(self, tick: int, buckets: dict[int, list[Any]]) -> None:
        """Write one tick: per channel the JSON messages, or the (index, payload) records of a
        columns channel.  Channel ids follow the canonical order, so writing the channels in id
        order is the canonical order."""
        log_time = tick * self.tick_ns
        add = self._writer.add_message
        for channel in sorted(buckets):
            items = buckets[channel]
            if isinstance(items, bytes):  # a packed message made already
                add(channel, log_time, items, log_time, tick)
            elif channel in self.packed:
                items.sort(key=lambda item: item[0])
                items = buckets[channel] = packed.encode(columns.table_of(self.kind_of[channel], items))
                add(channel, log_time, items, log_time, tick)
            else:
                for data in items:
                    add(channel, log_time, data, log_time, tick)
        self.scene.write(tick, buckets.get(self.pose_channel), buckets.get(self.plan_channel),
                         buckets.get(self.obstacle_channel), buckets.get(self.bearing_channel),
                         buckets.get(self.estimate_channel), buckets.get(self.formation_channel))
        self.ticks_written = tick + 1
        if self.live is not None:
            self.live.time(log_time)
        if (tick + 1) % self.flush_every == 0:
            self._writer.flush()

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        if not self.closed:
            self._writer.finish()
            self._file.close()
            self.closed = True


def end_event(messages: dict[str, list[dict[str, Any]]]) -> dict[str, Any] | None:
    """The last /events message of an end kind (topics.END_KINDS) among ``messages``, if any."""
    return next((e for e in reversed(messages.get(topics.EVENTS, [])) if e["kind"] in topics.END_KINDS), None)


class RecordingError(ValueError):
    """A file that is not a flowform recording (one line)."""


class _RunMetadata:
    """The run id and robot count of a recording's ``run`` metadata."""

    run: dict[str, str]

    @property
    def run_id(self) -> str:
        return self.run["run_id"]

    @property
    def n_robots(self) -> int:
        return int(self.run["n_robots"])


@dataclass
class Recording(_RunMetadata):
    """A recording read back: the scenario, and every message by topic in tick order."""

    path: Path
    scenario: dict[str, Any]
    run: dict[str, str]
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    truncated: bool = False
    truncation_reason: str = ""
    #: the ``environment`` metadata (protocol/environment.py), {} for a recording made before it
    environment: dict[str, str] = field(default_factory=dict)
    #: the first message that does not decode (channel, tick, cause), "" if none: the recording
    #: holds the ticks before it
    unreadable: str = ""
    #: channel topic -> its message encoding (json, protobuf; flowform.columns in older recordings)
    encodings: dict[str, str] = field(default_factory=dict)

    @property
    def ticks(self) -> int:
        return len(self.messages.get(topics.CLOCK, []))

    def counts(self) -> dict[str, int]:
        return {t: len(m) for t, m in self.messages.items()}

    @property
    def end_event(self) -> dict[str, Any] | None:
        """The /events message that ended the run (arrived, timeout, collision, fault), if recorded."""
        return end_event(self.messages)

    @property
    def incomplete_reason(self) -> str:
        """Why the recording does not hold the whole run, "" if it does: the one rule that
        ``flowform info``, ``report`` and ``view`` use.  A recording is complete when its file is
        whole (it has its MCAP footer) and it holds the event that ended the run; a run that
        was stopped (Ctrl-C, a killed world) may leave a whole file without that event."""
        if self.unreadable:
            return f"{self.unreadable} (the ticks before it are kept)"
        if self.truncated:  # every whole chunk was read: the ticks up to the cut
            kept = f"; ticks 0..{self.ticks - 1} kept" if self.ticks else "; no whole tick before the cut"
            return f"file is truncated: {self.truncation_reason}{kept}"
        if self.end_event is None:
            return f"recording ends before the run did (no end event after {self.ticks} ticks)"
        return ""

    @property
    def complete(self) -> bool:
        """Whether the recording holds the whole run (:attr:`incomplete_reason`)."""
        return not self.incomplete_reason


@dataclass
class RawRecording(_RunMetadata):
    """A recording's file read and checked, its messages still encoded: the bytes of each
    channel's messages (by channel topic: ``/clock``, ``/robot/*/pose``, ...) in file order.
    :func:`decode_recording` makes the :class:`Recording`; ``flowform replay`` compares the
    bytes of most messages without decoding them one by one (flowform_cli/replay_steps.py)."""

    path: Path
    scenario: dict[str, Any]
    run: dict[str, str]
    raw: dict[str, list[bytes]]
    kinds: dict[str, str]  # channel topic -> message kind
    truncated: bool = False
    truncation_reason: str = ""
    #: the ``environment`` metadata (protocol/environment.py), {} for a recording made before it
    environment: dict[str, str] = field(default_factory=dict)
    #: channel topic -> its message encoding (json, protobuf; flowform.columns in older recordings)
    encodings: dict[str, str] = field(default_factory=dict)
    #: channel topic -> the tick (MCAP sequence) of each of its messages in ``raw``
    sequences: dict[str, list[int]] = field(default_factory=dict)

    @property
    def ticks(self) -> int:
        return len(self.raw.get(topics.CLOCK, []))

    def stack(self, topic: str) -> columns.Stack | None:
        """The messages of a columns topic decoded at once (packed.decode_stack, or
        columns.decode_stack for a recording made before the packed messages)."""
        decode = columns.decode_stack if self.encodings.get(topic) == COLUMNS_ENCODING else packed.decode_stack
        return decode(self.raw[topic], self.kinds[topic], range(1, self.n_robots + 1))


def read_recording(path: str | Path) -> Recording:
    """Read a recording, complete or truncated; :class:`RecordingError` (one line) if it is
    not one, or if it is corrupt.

    Truncated (the file ends early: a killed run) is not corrupt: every complete chunk is
    kept and the recording is flagged ``truncated``.  Corrupt is refused: a chunk or data
    section whose CRC does not match (message bytes changed), a chunk that does not
    decompress, a record that cannot be parsed, metadata that disagrees with the attachment
    or with itself, an embedded scenario that does not validate, a message that is not a
    JSON object of its channel's schema or nests deeper than flowform.limits.MAX_NESTING.
    """
    return decode_recording(read_raw(path))


def read_raw(path: str | Path) -> RawRecording:
    """:func:`read_recording` up to decoding the messages: the file, its CRCs, its metadata and
    embedded scenario are checked (RecordingError as there), the messages are not."""
    path = Path(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None
    channels: dict[int, tuple[str, str]] = {}
    encodings: dict[str, str] = {}
    schemas: dict[int, str] = {}  # schema id -> name
    metadata: dict[str, dict[str, str]] = {}
    attachment: bytes | None = None
    raw: dict[str, list[bytes]] = defaultdict(list)
    sequences: dict[str, list[int]] = defaultdict(list)
    scene_channels: set[int] = set()
    finished, reason = False, ""
    footer: Footer | None = None
    with stream:
        reader = StreamReader(stream, record_size_limit=limits.MAX_RECORD_BYTES, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    if record.channel_id not in channels:
                        if record.channel_id in scene_channels:
                            continue  # derived from the rest (protocol/scene.py): not read back
                        raise RecordingError(f"{path}: corrupt: a message on channel {record.channel_id}, "
                                             "which no channel record declares")
                    topic = channels[record.channel_id][0]
                    raw[topic].append(record.data)
                    sequences[topic].append(record.sequence)
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    if record.topic in scene.SCENE_TOPICS:
                        if record.message_encoding != packed.ENCODING or \
                                schemas.get(record.schema_id) != scene.SCENE_TOPICS[record.topic]:
                            raise RecordingError(f"{path}: channel {record.topic}: not a "
                                                 f"{scene.SCENE_TOPICS[record.topic]} channel")
                        scene_channels.add(record.id)
                        continue
                    try:
                        channels[record.id] = (record.topic, topics.COLUMNS.get(record.topic)
                                               or topics.kind_of(record.topic))
                    except ValueError as exc:
                        raise RecordingError(f"{path}: corrupt: {_clip(str(exc))}") from None
                    expected = _encoding_of(record.topic, record.message_encoding, schemas.get(record.schema_id))
                    if expected is not None:
                        raise RecordingError(f"{path}: channel {record.topic}: {expected}")
                    encodings[record.topic] = record.message_encoding
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment) and record.name == "scenario.json":
                    attachment = bytes(record.data)
                elif isinstance(record, (DataEnd, Footer)):
                    finished = True
                    footer = record if isinstance(record, Footer) else footer
        except (EndOfFile, struct.error, EOFError) as exc:  # the file ends inside a record: truncated
            reason = str(exc) or type(exc).__name__
            if not metadata:
                raise RecordingError(f"{path}: not an MCAP recording ({reason or 'too short'})") from None
        except RecordingError:
            raise
        except (CRCValidationError, McapError, ValueError, KeyError, LookupError, ZstdError, MemoryError,
                RuntimeError, OverflowError) as exc:
            where = "not an MCAP recording" if not metadata else "corrupt"
            raise RecordingError(f"{path}: {where}: {_clip(str(exc) or type(exc).__name__)}") from None
        if footer is not None and footer.summary_start and footer.summary_crc:
            _check_summary(path, stream, footer)
    if "scenario" not in metadata or "run" not in metadata:
        raise RecordingError(f"{path}: MCAP file without flowform scenario/run metadata")
    scenario, run = _check_metadata(path, metadata, attachment)
    truncated = not finished
    if truncated and not reason:
        reason = "file ends before the MCAP footer"
    return RawRecording(path, scenario, run, dict(raw), dict(channels.values()), truncated,
                        reason if truncated else "", dict(metadata.get("environment", {})), encodings,
                        dict(sequences))


def _encoding_of(topic: str, encoding: str, schema: str | None) -> str | None:
    """Why a channel's message encoding and schema are not those its topic is recorded in
    (json with the kind's JSON schema; protobuf with the kind's packed message, or the older
    flowform.columns, for a columns topic), or None."""
    kind = topics.COLUMNS.get(topic)
    if kind is None:
        if encoding != codec.MESSAGE_ENCODING:
            return f"unknown message encoding {_clip(encoding, 40)!r} (expected json)"
        return None
    if encoding == packed.ENCODING:
        if schema != packed.schema_name(kind):
            return f"schema {_clip(str(schema), 40)!r} is not {packed.schema_name(kind)}"
        return None
    if encoding == COLUMNS_ENCODING:
        return None
    return f"unknown message encoding {_clip(encoding, 40)!r} (expected protobuf)"


def decode_recording(raw: RawRecording) -> Recording:
    """The :class:`Recording` of a raw one: every message decoded and checked against its
    channel's schema.  A message that is not (a writer's fault: its bytes passed their CRC)
    ends the recording there: the ticks before it are kept, and the recording is flagged
    truncated with the channel, the tick and the cause."""
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    n, moving = raw.n_robots, topics.moving_obstacles(raw.scenario)
    bad: tuple[int, str] | None = None  # (tick, why) of the earliest bad message
    for topic, datas in raw.raw.items():
        kind = raw.kinds[topic]
        encoding = raw.encodings.get(topic, COLUMNS_ENCODING if topic in topics.COLUMNS else codec.MESSAGE_ENCODING)
        indices = {i for spec in TABLE if spec.kind == kind for i in robots_of(spec, n, moving)}
        ticks = raw.sequences.get(topic) or list(range(len(datas)))
        shapes: dict[tuple[bool, bytes], columns.Shape] = {}
        for tick, data in zip(ticks, datas, strict=True):
            if bad is not None and tick >= bad[0]:
                break
            try:
                if encoding == packed.ENCODING:
                    for index, payload in packed.decode(data, kind, indices):
                        messages[topics.topic(kind, index)].append((tick, payload))
                elif encoding == COLUMNS_ENCODING:
                    for index, payload in columns.decode(data, kind, indices, shapes):
                        messages[topics.topic(kind, index)].append((tick, payload))
                else:
                    messages[topic].append((tick, codec.check(kind, codec.decode(data))))
            except codec.MessageError as exc:
                bad = (tick, f"channel {topic}, tick {tick}: a message that does not decode: {_clip(str(exc))}")
                break
    kept = {topic: [payload for tick, payload in items if bad is None or tick < bad[0]]
            for topic, items in messages.items()}
    return Recording(raw.path, raw.scenario, raw.run, defaultdict(list, kept), raw.truncated, raw.truncation_reason,
                     raw.environment, "" if bad is None else bad[1], raw.encodings)


def _check_summary(path: Path, stream: BinaryIO, footer: Footer) -> None:
    """The summary section's CRC (the footer's summary_crc: every byte from the summary's
    start through the footer's summary_offset_start field), which the stream reader skips."""
    end = stream.seek(0, 2) - len(MCAP_MAGIC) - 4  # the footer's CRC field, then the magic
    if not 0 < footer.summary_start <= end or end - footer.summary_start > limits.MAX_RECORD_BYTES:
        raise RecordingError(f"{path}: corrupt: the footer's summary offset {footer.summary_start} is outside the file")
    stream.seek(footer.summary_start)
    if zlib.crc32(stream.read(end - footer.summary_start)) != footer.summary_crc:
        raise RecordingError(f"{path}: corrupt: crc validation failed in the summary section")


def _check_metadata(path: Path, metadata: dict[str, dict[str, str]],
                    attachment: bytes | None) -> tuple[dict[str, Any], dict[str, str]]:
    """The scenario and run metadata, checked: the metadata record is covered by no chunk
    CRC, so its scenario must equal the attachment (which a truncated file may lack), parse,
    validate, and agree with the run's robot count and tick."""
    text = metadata["scenario"].get("json", "")
    if attachment is not None and attachment != text.encode():
        raise RecordingError(f"{path}: corrupt: the scenario metadata and the scenario.json attachment differ")
    try:
        scenario = json.loads(text, parse_constant=codec.no_constant)
    except (ValueError, RecursionError) as exc:
        raise RecordingError(f"{path}: corrupt scenario metadata: {_clip(str(exc))}") from None
    try:
        checked = scenario_from_dict(scenario, "embedded scenario")
    except ScenarioError as exc:
        raise RecordingError(f"{path}: {_clip(str(exc), 300)}") from None
    run = metadata["run"]
    missing = {"run_id", "n_robots", "tc"} - run.keys()
    if missing:
        raise RecordingError(f"{path}: run metadata without {', '.join(sorted(missing))}")
    if run["n_robots"] != str(checked.n_robots) or run["tc"] != repr(checked.tc):
        raise RecordingError(f"{path}: corrupt: run metadata (n_robots {_clip(run['n_robots'])}, tc "
                             f"{_clip(run['tc'])}) disagrees with the scenario ({checked.n_robots} robots, tc "
                             f"{checked.tc!r})")
    return scenario, run


def _clip(text: str, most: int = 160) -> str:
    text = " ".join(text.split())
    return text if len(text) <= most else text[:most - 3] + "..."
