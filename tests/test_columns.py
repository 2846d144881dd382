"""Columns: a tick's per-robot messages of one kind as one recorded message, rebuilt exactly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from flowform_protocol import codec, columns, topics
from flowform_protocol.codec import MessageError
from flowform_protocol.messages import Bearing, Command, Estimate
from flowform_protocol.recording import read_recording

ROOT = Path(__file__).resolve().parents[1]


def _records(messages) -> list[tuple[int, dict]]:
    return [(topics.robot_of(topic), payload) for topic, payload in (m.record() for m in messages)]


def _round_trip(kind: str, records: list[tuple[int, dict]]) -> list[tuple[int, dict]]:
    data = columns.encode(records)
    assert columns.encode(records) == data  # deterministic
    back = columns.decode(data, kind, range(1, 200))
    assert back == records
    # key for key and value for value: the same JSON bytes, so 1, 1.0 and true stay apart
    assert [codec.encode(p) for _, p in back] == [codec.encode(p) for _, p in records]
    return back


def test_commands_of_every_shape_come_back_exactly():
    cmds = [Command(1, "r", 7, 0.9998337577594396, -0.0, "running", 1.0975037181844545)]
    cmds += [Command(i, "r", 7, 0.03 * i, -0.24, safety=True if i % 3 == 0 else None) for i in range(2, 40)]
    cmds += [Command(40, "r", 7, 0, 1e-300), Command(41, "r", 7, 5e-324, -1.7976931348623157e308)]  # an int v
    back = _round_trip("cmd", _records(cmds))
    assert type(back[-2][1]["v"]) is int and math.copysign(1.0, back[0][1]["omega"]) == -1.0


def test_re_linked_bearings_and_estimates_with_and_without_excitation():
    bearings = [Bearing(i, "r", 3, -1.5 + i * 1e-3, 0.25, None if i < 5 else i - 2) for i in range(2, 9)]
    _round_trip("bearing", _records(bearings))
    estimates = [Estimate(i, "r", 3, 1.0 / i, -1.6, 0.03, [float(i * j) + 0.5 for j in range(9)], 1e-4,
                          0.0078 if i % 2 else None) for i in (2, 3, 5, 8)]  # a subset of the robots
    _round_trip("estimate", _records(estimates))


def test_a_non_finite_float_or_a_robot_twice_is_refused():
    with pytest.raises(ValueError, match="not JSON compliant"):
        columns.encode(_records([Command(2, "r", 0, math.nan, 0.0)]))
    with pytest.raises(ValueError, match="increasing"):
        columns.encode(_records([Command(2, "r", 0, 0.5, 0.0), Command(2, "r", 0, 0.5, 0.0)]))


def test_malformed_columns_are_one_line():
    good = columns.encode(_records([Command(i, "r", 1, 0.5, 0.25) for i in range(2, 5)]))
    first, shape, block = good.split(b"\n", 2)
    values = np.frombuffer(block, dtype=np.uint8).reshape(8, -1).T.copy().view("<f8").ravel()
    values[-1] = math.inf
    nan = values.view(np.uint8).reshape(-1, 8).T.tobytes()
    cases = {
        good[:-1]: "float block holds",
        first + b"\n" + shape: "not three parts",
        b'{"run_id":1,"tick":1}\n' + shape + b"\n" + block: "first line",
        first + b'\n{"robots":[2,3],"records":[],"use":[0]}\n' + block: "equal lengths",
        first + shape.replace(b"[2,3,4]", b"[4,3,2]") + b"\n" + block: "not three parts",
        first + b"\n" + shape.replace(b"[2,3,4]", b"[4,3,2]") + b"\n" + block: "increasing indices",
        first + b"\n" + shape.replace(b'"use":[0,0,0]', b'"use":[0,0,5]') + b"\n" + block: "template object",
        first + b"\n" + shape.replace(b'"v":null', b'"v":[null,1]') + b"\n" + block: "mixes null",
        first + b"\n" + shape.replace(b'"v":null', b'"v":"fast"') + b"\n" + block[:-24]: "cmd message",
        first + b"\n" + shape + b"\n" + nan: "NaN or infinite",
    }
    for data, needle in cases.items():
        with pytest.raises(MessageError, match=needle) as err:
            columns.decode(data, "cmd", range(1, 5))
        assert "\n" not in str(err.value)


def test_a_recording_holds_one_packed_message_per_kind_per_tick():
    path = ROOT / "recordings" / "cascade10-2s.mcap"
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        by_topic = {c.topic: c for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
    ticks = read_recording(path).ticks
    for name in ("/robot/*/pose", "/robot/*/bearing", "/robot/*/cmd", "/robot/*/estimate"):
        assert by_topic[name].message_encoding == "protobuf" and counts[by_topic[name].id] == ticks
    assert not any(t.endswith(("/pose", "/cmd")) and "*" not in t for t in by_topic)
    rec = read_recording(path)
    assert [m["tick"] for m in rec.messages[topics.estimate(10)]] == list(range(ticks))


def test_a_recording_with_one_json_channel_per_topic_reads_the_same(tmp_path):
    """The layout before columns (every topic its own JSON channel) still reads, to the same messages."""
    from flowform_cli.bench import write_json_per_topic

    rec = read_recording(ROOT / "recordings" / "paper-5s.mcap")
    by_tick: list[list[tuple[str, dict]]] = [[] for _ in range(rec.ticks)]
    for topic, msgs in rec.messages.items():
        for m in msgs:
            by_tick[m["tick"]].append((topic, m))
    old = tmp_path / "old.mcap"
    write_json_per_topic(old, rec.scenario, rec.run_id, by_tick)
    with open(old, "rb") as stream:
        assert {c.message_encoding for c in make_reader(stream).get_summary().channels.values()} == {"json"}
    assert read_recording(old).messages == rec.messages


@pytest.mark.parametrize("seed", range(6))
def test_a_table_of_arrays_encodes_to_the_bytes_of_its_records(seed):
    """encode_table (the followers' estimates straight from the batch's arrays) gives the
    bytes encode gives for the records built from the same arrays, whatever optional fields
    are present where, including none, all, one robot, signed zeros and subnormals."""
    rng = np.random.default_rng(seed)
    m = [1, 2, 7, 99, 150, 3][seed]
    robots = sorted(rng.choice(np.arange(2, 400), size=m, replace=False).tolist())
    x, cov, obs = rng.normal(size=(m, 3)), rng.normal(size=(m, 3, 3)), rng.uniform(0, 2, m)
    x[0, 1], obs[-1] = -0.0, 5e-324
    excitation = np.where(rng.uniform(size=m) < [0.5, 0.0, 1.0, 0.3, 0.9, 0.5][seed], rng.normal(size=m), np.nan)
    records = [(robot, Estimate(robot, "run-1", 42, *x[r].tolist(), cov[r].reshape(9).tolist(), float(obs[r]),
                                None if np.isnan(excitation[r]) else float(excitation[r])).record()[1])
               for r, robot in enumerate(robots)]
    table = columns.encode_table(robots, {"run_id": "run-1", "tick": 42},
                                 [("rho", x[:, 0]), ("phi", x[:, 1]), ("alpha", x[:, 2]),
                                  ("covariance", cov.reshape(m, 9)), ("observability", obs),
                                  ("excitation", excitation)], optional=("excitation",))
    assert table == columns.encode(records)
    assert columns.decode(table, "estimate", range(1, 400)) == records


def test_a_table_with_a_float_that_is_not_json_is_refused():
    with pytest.raises(ValueError, match="not JSON compliant"):
        columns.encode_table([2, 3], {"run_id": "r", "tick": 0}, [("v", np.array([1.0, np.inf]))])
    with pytest.raises(ValueError, match="not JSON compliant"):
        columns.encode_table([2, 3], {"run_id": "r", "tick": 0}, [("v", np.array([np.nan, 1.0]))])
    with pytest.raises(ValueError, match="increasing"):
        columns.encode_table([3, 2], {"run_id": "r", "tick": 0}, [("v", np.array([1.0, 2.0]))])
    with pytest.raises(ValueError, match="common must be"):  # encode would keep them in the template
        columns.encode_table([2, 3], {"tick": 0, "run_id": "r"}, [("v", np.array([1.0, 2.0]))])


@pytest.mark.parametrize("seed", range(8))
def test_a_table_with_fields_on_some_records_encodes_to_the_bytes_of_its_records(seed):
    """encode_table and columns.Table with non-float fields present on some records (a status,
    a re-linked leader's index, a safety flag) and an optional float, on few or many of the
    records, give the records messages.py would build and the bytes encode gives for them."""
    rng = np.random.default_rng(seed)
    m = [1, 2, 5, 40, 99, 3, 60, 7][seed]
    robots = sorted(rng.choice(np.arange(1, 300), size=m, replace=False).tolist())
    share = [0.0, 0.5, 1.0, 0.05, 0.02, 0.7, 0.3, 0.1][seed]
    v, w = rng.normal(size=m), rng.normal(size=m)
    flow = np.where(rng.uniform(size=m) < share, rng.normal(size=m), np.nan)
    status = {r: str(rng.choice(["running", "arrived"])) for r in range(m) if rng.uniform() < share}
    leader = {r: int(rng.integers(1, 3)) for r in range(m) if rng.uniform() < share}
    safety = {r: True for r in range(m) if rng.uniform() < share}
    fields = [("v", v), ("omega", w), ("status", status), ("flow_speed", flow), ("leader", leader), ("safety", safety)]
    records = []
    for r, robot in enumerate(robots):
        payload = {"run_id": "run-2", "tick": 7, "v": float(v[r]), "omega": float(w[r])}
        for name, column in fields[2:]:
            value = column.get(r) if isinstance(column, dict) else None if np.isnan(column[r]) else float(column[r])
            if value is not None:
                payload[name] = value
        records.append((robot, payload))
    table = columns.Table("cmd", robots, {"run_id": "run-2", "tick": 7}, fields, ("flow_speed",))
    assert [p for _, p in table.records()] == [p for _, p in records]
    assert [table.row(r) for r in range(m)] == [p for _, p in records]
    assert table.encode_legacy() == columns.encode(records)
    with pytest.raises(ValueError, match="a float, a null or a record"):
        columns.encode_table([1], {}, [("v", np.zeros(1)), ("status", {0: 1.5})])
    with pytest.raises(ValueError, match="a float, a null or a record"):  # a template slot with no float
        columns.encode_table([1], {}, [("v", np.zeros(1)), ("status", {0: None})])


def test_a_table_with_a_few_flagged_records_encodes_to_the_bytes_of_its_records():
    """The common commands table (one optional float shape, a few flagged records: the path
    that groups only those) against encode of the records."""
    v = np.linspace(-1.0, 1.0, 20)
    for flagged in ({0: True}, {3: True, 7: True}, {0: True, 19: True}, {5: True, 6: True, 8: True}):
        fields = [("v", v), ("omega", -v), ("status", {0: "running"} if 0 in flagged else {}), ("safety", flagged)]
        records = [(r + 1, {"run_id": "r", "tick": 1, "v": float(v[r]), "omega": float(-v[r]),
                            **({"status": "running"} if r == 0 and 0 in flagged else {}),
                            **({"safety": True} if r in flagged else {})}) for r in range(20)]
        table = columns.Table("cmd", list(range(1, 21)), {"run_id": "r", "tick": 1}, fields)
        assert table.encode_legacy() == columns.encode(records)
        assert [p for _, p in table.records()] == [p for _, p in records]
