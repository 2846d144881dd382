"""Bad input of every kind ends in one line naming the file and the cause, exit code 2, within
the bounds of flowform/limits.py; and a recording is never overwritten without --force.
(The seeded fuzzing of the same paths is tests/test_fuzz.py.)"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from flowform import limits, safe_yaml
from flowform.panel import PanelField, circle_nodes
from flowform.scenario import ScenarioError, load_scenario
from flowform_cli.cosim import free_port, run_cosim
from flowform_cli.fuzz import run_in_process
from flowform_protocol.recording import RecordingError, read_recording

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
GOLDEN = ROOT / "recordings" / "paper-5s.mcap"


def _paper() -> dict:
    return yaml.safe_load(PAPER.read_text())


def _refused(argv: list[str], *needles: str) -> str:
    """Run the command in process: exit 2, one line on stderr holding every needle."""
    out = run_in_process(argv, timeout=60)
    assert not out.traceback and not out.hung and not out.warned, (out.traceback, out.warned)
    assert out.code == 2, (out.code, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _write(tmp_path: Path, data: dict | bytes, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else yaml.safe_dump(data).encode())
    return path


# -- scenario files ------------------------------------------------------------------------
def test_invalid_utf8_deep_nesting_and_size_are_one_line(tmp_path):
    text = PAPER.read_bytes()
    _refused(["panels", str(_write(tmp_path, text[:200] + b"\xc3\x28" + text[200:]))], "s.yaml", "not UTF-8")
    _refused(["panels", str(_write(tmp_path, b"flow: " + b"[" * 50000 + b"]" * 50000))], "nested deeper than")
    _refused(["panels", str(_write(tmp_path, b"# " + b"x" * (limits.MAX_FILE_BYTES + 1)))], "larger than")
    _refused(["panels", "/dev/zero"], "larger than")
    _refused(["panels", str(tmp_path)], "is a directory")


def test_alias_bombs_and_self_referential_aliases_are_refused(tmp_path):
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    _refused(["panels", str(_write(tmp_path, ("\n".join(lines) + "\n").encode()))], "items")
    _refused(["panels", str(_write(tmp_path, PAPER.read_bytes() + b"\ndescription: &d [*d]\n"))])


def test_duplicate_keys_are_refused_naming_the_key(tmp_path):
    text = PAPER.read_text().replace("panels_per_obstacle: 10", "panels_per_obstacle: 10\npanels_per_obstacle: 12")
    line = _refused(["panels", str(_write(tmp_path, text.encode()))], "duplicate key 'panels_per_obstacle'")
    assert "line" in line
    # keys merged in with << may be overridden: not duplicates
    assert safe_yaml.load("b: &b {a: 1, c: 2}\nx:\n  <<: *b\n  a: 3\n")["x"] == {"a": 3, "c": 2}


@pytest.mark.parametrize(("edit", "needles"), [
    (lambda d: d.update(seed=10 ** 30), ["seed: must be <= 9223372036854775807", "1000000000000000000000000000000"]),
    (lambda d: d.update(seed=10 ** 400), ["seed:", "an integer of 1329 bits"]),
    (lambda d: d["robot"].update(radius=1e300), ["robot.radius: must be <= 1e+06"]),
    (lambda d: d["leader"].update(goal=[-1e7, 0]), ["leader.goal[0]: must be within +-1e+06"]),
    (lambda d: d.update(panels_per_obstacle=4000), ["panels_per_obstacle: must be <= 1000"]),
    (lambda d: d.update(tc=1e-12), ["tc: must be >= 0.0001"]),
    (lambda d: d.update(duration=1e6, tc=0.01), ["duration:", "more than 10000000 ticks"]),
    (lambda d: d["obstacles"].append(dict(d["obstacles"][0])), ["obstacles[2].points: the same outline as "
                                                                 "obstacles[0]"]),
    (lambda d: d["obstacles"][0].update(name="a\nb"), ["obstacles[0].name: must be one line"]),
    (lambda d: d.update(obstacles=[{"points": [[k * 9.0, 80.0], [k * 9.0 + 1, 80.0], [k * 9.0, 81.0]]}
                                   for k in range(limits.MAX_OBSTACLES + 1)]), ["obstacles: 201 items: at most 200"]),
    (lambda d: d.update(panels_per_obstacle=999) or d["obstacles"].append({"points": [[90, 0], [91, 0], [90, 1]]}),
     ["obstacles: 2997 panels in all: at most 2000"]),
    (lambda d: d["formation"].update(followers=d["formation"]["followers"] * 600), ["formation.followers: 1200 items"]),
    (lambda d: d.update({"x" * 10000: 1}), ["unknown key"]),
    (lambda d: d["obstacles"][0].update(motion={"type": [1, 2]}), ["obstacles[0].motion.type: expected one of"]),
])
def test_every_number_and_count_is_bounded(tmp_path, edit, needles):
    data = _paper()
    edit(data)
    line = _refused(["panels", str(_write(tmp_path, data))], "s.yaml", *needles)
    assert len(line) < 400


def test_a_singular_panel_system_is_refused():
    """Two boundaries on top of each other make the influence matrix singular: refused by its
    estimated condition number before any solve is trusted."""
    from flowform.scenario import _check_panel_system

    class Body:
        def __init__(self, boundary):
            self.boundary = boundary

    one = circle_nodes((0.0, 0.0), 1.0, 12)
    with pytest.raises(ScenarioError, match="panel system is singular"):
        _check_panel_system(load_scenario(PAPER), [Body(one), Body(one.copy())])
    _check_panel_system(load_scenario(PAPER), [Body(one), Body(circle_nodes((5.0, 0.0), 1.0, 12))])


def test_condition_estimate_bounds_the_exact_one():
    """The field's condition number is the 1-norm one (flowform.linalg.condition_1): exact up to
    EXACT_CONDITION_PANELS panels, above that Higham's estimate from the LU, a lower bound within
    a small factor of the exact kappa_1."""
    from flowform.panel import EXACT_CONDITION_PANELS

    for n in (12, 40, 300):
        field = PanelField([circle_nodes((0.0, 0.0), 1.0, n), circle_nodes((3.0, 0.5), 0.7, n)])
        exact = np.linalg.cond(field.influence_matrix, 1)
        estimate = field.condition_estimate()
        assert field.condition_number == estimate
        if 2 * n > EXACT_CONDITION_PANELS:
            assert exact / 3 <= estimate <= exact * (1 + 1e-9)
        else:
            assert estimate == pytest.approx(exact, rel=1e-10)


# -- recordings ----------------------------------------------------------------------------
def _chunk_offset(data: bytes) -> int:
    """The offset of the first message byte inside the first chunk's compressed data."""
    return data.index(b"\x28\xb5\x2f\xfd") + 64  # zstd frame magic, a little way in


def test_changed_message_bytes_are_detected(tmp_path):
    data = bytearray(GOLDEN.read_bytes())
    pos = _chunk_offset(data)
    data[pos] ^= 0x01
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(data)
    with pytest.raises(RecordingError, match="corrupt"):
        read_recording(bad)
    _refused(["info", str(bad)], "flipped.mcap", "corrupt")


def test_changed_metadata_is_detected(tmp_path):
    data = GOLDEN.read_bytes()
    pos = data.index(b'"panels_per_obstacle":10')
    changed = data[:pos] + b'"panels_per_obstacle":11' + data[pos + 24:]  # the same length
    (tmp_path / "meta.mcap").write_bytes(changed)
    _refused(["report", str(tmp_path / "meta.mcap")], "corrupt: crc validation failed in DataEnd")
    # a truncated file has no data section CRC: the attachment (CRC'd) must equal the metadata
    (tmp_path / "cut.mcap").write_bytes(changed[: len(data) // 2])
    _refused(["report", str(tmp_path / "cut.mcap")], "scenario metadata and the scenario.json attachment differ")
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])  # unchanged but truncated: read
    assert read_recording(tmp_path / "cut.mcap").truncated


CLOCK_0 = b'{"run_id":"x","tick":0,"t":0.0}'


def test_crafted_recordings_are_one_line(tmp_path):
    from mcap.writer import Writer

    def craft(name: str, scenario: str, run: dict, messages: list[bytes] = ()) -> Path:
        path = tmp_path / name
        with open(path, "wb") as stream:
            writer = Writer(stream)
            writer.start()
            channel = writer.register_channel("/clock", "json", writer.register_schema("s", "jsonschema", b"{}"))
            writer.add_metadata("scenario", {"json": scenario})
            writer.add_metadata("run", run)
            for tick, message in enumerate(messages):
                writer.add_message(channel, tick * 10_000_000, message, tick * 10_000_000, tick)
            writer.finish()
        return path

    good = json.dumps(load_scenario(PAPER).to_dict())
    run = {"run_id": "x", "n_robots": "3", "tc": "0.01"}
    _refused(["info", str(craft("a.mcap", "{oops", run))], "corrupt scenario metadata")
    _refused(["info", str(craft("b.mcap", "[" * 100000 + "]" * 100000, run))], "corrupt scenario metadata")
    _refused(["info", str(craft("c.mcap", good, {"run_id": "x"}))], "run metadata without n_robots, tc")
    _refused(["info", str(craft("d.mcap", good, {**run, "n_robots": "99999999999999999999"}))], "disagrees")
    # a message that does not decode: the ticks before it are kept, and info names it
    for name, bad, cause in (("e.mcap", b"[" * 100000 + b"]" * 100000, "nested too deeply"),
                             ("f.mcap", b'{"tick": NaN}', "NaN is not a JSON number"),
                             ("g.mcap", b'{"tick": 1}', "clock message")):
        path = craft(name, good, run, [CLOCK_0, bad])
        out = subprocess.run([sys.executable, "-m", "flowform_cli.main", "info", str(path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and not out.stderr, out.stderr
        assert "1 ticks (0.01 s of sim time), INCOMPLETE: channel /clock, tick 1: a message that does not decode: " \
            in out.stdout and cause in out.stdout and "(the ticks before it are kept)" in out.stdout, out.stdout
        _refused(["replay", str(tmp_path / name), "--check"], "channel /clock, tick 1")
    hostile = load_scenario(PAPER).to_dict()
    hostile["obstacles"][0]["points"] = [[1e300, 1e300], [-1e300, 1e300], [0.0, -1e300]]
    _refused(["plot", str(craft("h.mcap", json.dumps(hostile), run)), "--out", str(tmp_path)], "embedded scenario")
    # no ticks: replay --check has nothing to compare, and says so
    _refused(["replay", str(craft("i.mcap", good, run)), "--check"], "no ticks to replay")


# -- flags and compose files ---------------------------------------------------------------
@pytest.mark.parametrize(("argv", "needle"), [
    (["run", str(PAPER), "--followers", "99999999999999999999"], "--followers: must be in 0..999"),
    (["run", str(PAPER), "--tick-timeout", "-1"], "--tick-timeout: must be > 0"),
    (["run", str(PAPER), "--tick-timeout", "nan"], "--tick-timeout: must be > 0"),
    (["run", str(PAPER), "--duration", "inf"], "--duration: must be a finite number > 0"),
    (["run", str(PAPER), "--seed", "-1"], "--seed: must be in 0.."),
    (["run", str(PAPER), "--followers", "100"], "at most 64"),
    (["bench", "panel", "--repeats", "0"], "--repeats: must be in 1..100"),
    (["view", str(GOLDEN), "--port", "0"], "--port: must be in 1..65535"),
    (["replay", str(GOLDEN), "--check", "--service", "follower", "--index", "1"], "--index: must be in 2.."),
])
def test_flags_are_bounded(argv, needle):
    _refused(argv, needle)


def test_bad_compose_files_are_one_line(tmp_path):
    compose = (ROOT / "compose.yaml").read_bytes()
    _refused(["up", "-f", str(_write(tmp_path, b"\xff" + compose, "c.yaml")), "--dry-run"], "c.yaml", "not UTF-8")
    _refused(["up", "-f", str(_write(tmp_path, b"services: {world: {}}\nservices: {}\n", "c.yaml")), "--dry-run"],
             "duplicate key 'services'")
    _refused(["up", "-f", str(_write(tmp_path, b"services:\n  world: {command: 3, environment: x}\n", "c.yaml")),
              "--dry-run"], "services.world.command: must be a list")
    _refused(["up", "-f", str(_write(tmp_path, b"services:\n  world: {deploy: 3}\n", "c.yaml")), "--dry-run"],
             "not a compose file that flowform up understands")
    _refused(["up", "-f", str(ROOT / "compose.yaml"), "--scale", "follower=99999999999999", "--dry-run"],
             "at most 64")


def test_bad_campaign_files_are_one_line(tmp_path):
    """Campaign files go through the same bounded YAML loader as scenarios and compose files."""
    campaign = (ROOT / "campaigns" / "panel-vs-apf.yaml").read_bytes()
    work = tmp_path / "out"
    _refused(["sweep", str(_write(tmp_path, b"\xff" + campaign, "c.yaml")), "--out", str(work)], "c.yaml", "not UTF-8")
    _refused(["sweep", str(_write(tmp_path, b"name: a\nname: b\n", "c.yaml")), "--out", str(work)],
             "c.yaml", "duplicate key 'name'")
    _refused(["sweep", str(_write(tmp_path, b"axes: " + b"[" * 5000 + b"]" * 5000, "c.yaml")), "--out", str(work)],
             "nested deeper than")
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    _refused(["sweep", str(_write(tmp_path, ("\n".join(lines) + "\n").encode(), "c.yaml")), "--out", str(work)],
             "items")


# -- recordings are never lost ---------------------------------------------------------------
def test_run_refuses_to_overwrite_a_recording_without_force(tmp_path):
    out = tmp_path / "run.mcap"
    shutil.copy(GOLDEN, out)
    before = out.read_bytes()
    _refused(["run", str(PAPER), "--bus", "none", "--duration", "0.05", "--out", str(out)], str(out), "--force")
    assert out.read_bytes() == before
    done = run_in_process(["run", str(PAPER), "--bus", "none", "--duration", "0.05", "--out", str(out), "--force",
                           "--quiet"])
    assert done.code == 1 and read_recording(out).ticks == 6  # ticks 0..5, then the time-out: exit 1, a new file


def test_logger_refuses_to_overwrite_before_the_bus_opens(tmp_path, capsys):
    from flowform_services.logger import main as logger

    out = tmp_path / "r.mcap"
    out.write_bytes(b"precious")
    assert logger(["--out", str(out), "--connect", "tcp/127.0.0.1:9", "--startup-timeout", "1"]) == 2
    assert "exists: give --force" in capsys.readouterr().err
    assert out.read_bytes() == b"precious"


@pytest.mark.slow
def test_a_scale_above_the_worlds_followers_is_refused_before_tick_0(tmp_path):
    """Three follower replicas claim an index from a world that runs with two followers: the
    world refuses before tick 0, naming the mismatch (FLOWFORM_FOLLOWERS vs the scale)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "scale", "--tick-timeout", "10", "--startup-timeout", "30"]
    client = ["--connect", endpoint, *common]
    py = [sys.executable, "-m"]
    out = tmp_path / "scale.mcap"
    commands = {"world": [*py, "flowform_services.world", "--scenario", str(PAPER), "--followers", "2",
                          "--listen", endpoint, "--duration", "2", *common],
                "logger": [*py, "flowform_services.logger", "--out", str(out), *client],
                "leader": [*py, "flowform_services.leader", *client]}
    commands.update({f"follower_{k}": [*py, "flowform_services.follower", *client] for k in (1, 2, 3)})
    result = run_cosim(commands)
    assert not result.ok
    assert any("1 follower replica(s) found no free robot index: the world runs with --followers 2" in e
               for e in result.errors), result.errors
    if out.exists():  # the fault is recorded at tick 0; no tick ran
        rec = read_recording(out)
        assert rec.ticks <= 1 and any(e.get("kind") == "fault" for e in rec.messages.get("/events", []))


def test_recordings_of_foreign_encodings_or_broken_packed_messages_are_one_line(tmp_path):
    """A channel in an encoding flowform does not record, a packed channel with another schema,
    a packed message that does not match its schema: one line naming the channel (and the tick);
    the ticks before a bad message are kept."""
    from mcap.writer import Writer

    from flowform_protocol import packed

    good = json.dumps(load_scenario(PAPER).to_dict())
    run = {"run_id": "x", "n_robots": "3", "tc": "0.01"}

    def craft(name: str, encoding: str, schema_name: str, messages: list[bytes]) -> Path:
        path = tmp_path / name
        with open(path, "wb") as stream:
            writer = Writer(stream)
            writer.start()
            clock = writer.register_channel("/clock", "json", writer.register_schema("s", "jsonschema", b"{}"))
            poses = writer.register_channel("/robot/*/pose", encoding, writer.register_schema(
                schema_name, "protobuf", packed.file_descriptor_set()))
            writer.add_metadata("scenario", {"json": good})
            writer.add_metadata("run", run)
            for tick, message in enumerate(messages):
                writer.add_message(clock, tick * 10_000_000, b'{"run_id":"x","tick":%d,"t":%r}' % (tick, tick * 0.01),
                                   tick * 10_000_000, tick)
                writer.add_message(poses, tick * 10_000_000, message, tick * 10_000_000, tick)
            writer.finish()
        return path

    def pose(tick: int) -> bytes:
        from flowform_protocol.columns import Table

        return packed.encode(Table("pose", [1, 2, 3], {"run_id": "x", "tick": tick},
                                   [(f, np.full(3, 0.5)) for f in ("t", "x", "y", "theta")]))

    _refused(["info", str(craft("a.mcap", "cbor", "flowform.Poses", [pose(0)]))],
             "channel /robot/*/pose: unknown message encoding 'cbor' (expected protobuf)")
    _refused(["info", str(craft("b.mcap", "protobuf", "flowform.Wrong", [pose(0)]))],
             "channel /robot/*/pose: schema 'flowform.Wrong' is not flowform.Poses")
    out = subprocess.run([sys.executable, "-m", "flowform_cli.main", "info",
                          str(craft("c.mcap", "protobuf", "flowform.Poses", [pose(0), pose(1), pose(2)[:-5]]))],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "2 ticks" in out.stdout, out.stdout + out.stderr
    assert "INCOMPLETE: channel /robot/*/pose, tick 2: a message that does not decode: " in out.stdout
    assert "cut off" in out.stdout
