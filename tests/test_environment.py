"""The ``environment`` metadata: a recording names what its numbers depend on, and a replay
that differs says which of those differ from this machine."""

from __future__ import annotations

import filecmp
import json
import platform
import subprocess
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import pytest
from conftest import PAPER, paper_scenario

from flowform import sources
from flowform_cli.main import main
from flowform_cli.replay import environment_note
from flowform_protocol import codec
from flowform_protocol.environment import KEYS, environment
from flowform_protocol.recording import CHUNK_SIZE, INDEX_TYPES, LIBRARY, RecordingWriter, read_raw, read_recording

EXPECTED = {**{name: metadata.version(name) for name in ("flowform", "numpy", "numba", "filterpy", "mcap")},
            "python": f"{sys.version_info.major}.{sys.version_info.minor}",
            "core": sources.digest(), "platform": f"{platform.system()}-{platform.machine()}",
            "numerics": "portable"}


def cli(*argvs: list[str]) -> list[subprocess.CompletedProcess]:
    """Run ``flowform ARGV`` for each argv, all at once (each is a process of its own)."""
    procs = [subprocess.Popen([sys.executable, "-m", "flowform_cli.main", *argv], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for argv in argvs]
    done = []
    for argv, proc in zip(argvs, procs, strict=True):
        out, err = proc.communicate(timeout=120)
        done.append(subprocess.CompletedProcess(argv, proc.returncode, out, err))
    return done


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The paper scenario run twice for 0.5 s by ``flowform run --bus none``."""
    work = tmp_path_factory.mktemp("environment")
    paths = (work / "a.mcap", work / "b.mcap")
    for proc in cli(*(["run", str(PAPER), "--bus", "none", "--duration", "0.5", "--out", str(p)] for p in paths)):
        assert proc.returncode in (0, 1), proc.stderr  # 1: the goal is not reached in 0.5 s
    return paths


def copy(src: Path, dst: Path, env: Callable[[dict[str, str]], dict[str, str] | None] = dict,
         tamper: bool = False) -> Path:
    """A record-by-record copy of a recording with the mcap writer: its ``environment`` metadata
    as ``env`` makes it (None: none); ``tamper``: the leader's plan's condition number one ulp off."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    plan = None
    with open(src, "rb") as stream, open(dst, "wb") as out:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, index_types=INDEX_TYPES,
                        enable_data_crcs=True)
        writer.start(profile="", library=LIBRARY)
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, Schema) and record.id not in schemas:  # (the summary repeats them)
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                              schemas[record.schema_id], record.metadata)
                plan = channels[record.id] if record.topic == "/leader/plan" else plan
            elif isinstance(record, Metadata):
                data = env(dict(record.metadata)) if record.name == "environment" else record.metadata
                if data is not None:
                    writer.add_metadata(record.name, data)
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                      record.data)
            elif isinstance(record, Message):
                data = record.data
                if tamper and channels[record.channel_id] == plan:
                    message = codec.decode(data)
                    message["condition_number"] *= 1 + 2 ** -52
                    data = codec.encode(message)
                writer.add_message(channels[record.channel_id], record.log_time, data, record.publish_time,
                                   record.sequence)
        writer.finish()
    return dst


def test_a_recording_names_its_environment_and_is_the_same_bytes_every_time(runs):
    a, b = runs
    assert filecmp.cmp(a, b, shallow=False)  # nothing of the time, the host or the path in it
    raw = read_raw(a)
    assert raw.environment == EXPECTED and tuple(raw.environment) == KEYS
    assert read_recording(a).environment == EXPECTED
    assert str(a.parent).encode() not in a.read_bytes()
    text, as_json = cli(["info", str(a)], ["info", str(a), "--json"])
    assert text.returncode == as_json.returncode == 0
    assert (f"  environment: {EXPECTED['platform']}, flowform {EXPECTED['flowform']}, core {EXPECTED['core']}, "
            f"python {EXPECTED['python']}, "
            f"numpy {EXPECTED['numpy']},") in text.stdout
    assert json.loads(as_json.stdout)["environment"] == EXPECTED


def test_the_filterpy_reference_is_per_machine(tmp_path):
    batched = paper_scenario().to_dict()
    reference = json.loads(json.dumps(batched))
    reference["estimator"]["implementation"] = "filterpy"
    assert environment(batched)["numerics"] == "portable"
    assert environment(reference) == {**EXPECTED, "numerics": "per-machine"}
    writer = RecordingWriter(tmp_path / "ref.mcap", reference, "ref")
    writer.close()
    assert read_raw(tmp_path / "ref.mcap").environment["numerics"] == "per-machine"


def _one_line_difference(proc: subprocess.CompletedProcess, path: Path) -> str:
    """The environment part of ``flowform replay --check``'s one line on a difference."""
    assert proc.returncode == 1 and proc.stdout == "" and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1
    head = f"flowform replay: {path}: first difference at tick 0 on /leader/plan: field 'condition_number': recorded "
    assert proc.stderr.startswith(head)
    return proc.stderr.rstrip().split("; ", 1)[1]


def test_a_difference_names_the_versions_that_differ(runs, tmp_path):
    a, _ = runs
    old = copy(a, tmp_path / "old-numpy.mcap", lambda e: {**e, "numpy": "0.0.0"}, tamper=True)
    same = copy(a, tmp_path / "same.mcap", tamper=True)
    moved = copy(a, tmp_path / "moved.mcap", lambda e: {**e, "platform": "Darwin-arm64", "numba": "0.61.0",
                                                          "numerics": "per-machine"}, tamper=True)
    procs = cli(*(["replay", str(path), "--check"] for path in (old, same, moved)))
    assert _one_line_difference(procs[0], old) == f"recorded with numpy 0.0.0 (this machine: numpy {EXPECTED['numpy']})"
    assert _one_line_difference(procs[1], same) == (
        f"same versions and platform as the recording ({EXPECTED['platform']}, flowform {EXPECTED['flowform']}, "
        f"core {EXPECTED['core']}, python {EXPECTED['python']}, numpy {EXPECTED['numpy']}, numba {EXPECTED['numba']}, "
        f"filterpy {EXPECTED['filterpy']}, mcap {EXPECTED['mcap']})")
    assert _one_line_difference(procs[2], moved) == (
        f"recorded on Darwin-arm64 with numba 0.61.0 (this machine: {EXPECTED['platform']}, "
        f"numba {EXPECTED['numba']}); "
        "its numerics depend on the CPU (filterpy estimator)")


def test_a_recording_without_environment_is_read_and_says_so(runs, tmp_path):
    a, _ = runs
    intact = copy(a, tmp_path / "before.mcap", lambda e: None)
    tampered = copy(a, tmp_path / "before-tampered.mcap", lambda e: None, tamper=True)
    assert read_raw(intact).environment == read_recording(intact).environment == {}
    text, as_json, replay, differs = cli(["info", str(intact)], ["info", str(intact), "--json"],
                                         ["replay", str(intact), "--check"], ["replay", str(tampered), "--check"])
    assert text.returncode == as_json.returncode == replay.returncode == 0, text.stderr + replay.stderr
    assert "  environment: not recorded (recorded before flowform named its environment)\n" in text.stdout
    assert json.loads(as_json.stdout)["environment"] == {}
    assert "matches the recording bit for bit" in replay.stdout
    assert _one_line_difference(differs, tampered) == "recorded before flowform named its environment"


def test_an_environment_record_without_some_keys_is_no_crash(runs, tmp_path, capsys):
    a, _ = runs
    partial = copy(a, tmp_path / "partial.mcap", lambda e: {"numpy": "0.0.0", "odd key": "a\nb"}, tamper=True)
    assert main(["info", str(partial)]) == 0
    assert "  environment: numpy 0.0.0, odd key a b\n" in capsys.readouterr().out
    note = environment_note(read_recording(partial))
    assert note.startswith(f"recorded with numpy 0.0.0 (this machine: numpy {EXPECTED['numpy']}); its environment "
                           f"record lacks platform, flowform, core, python, numba, filterpy, mcap (this machine: "
                           f"{EXPECTED['platform']}, flowform {EXPECTED['flowform']}, ")
    assert "\n" not in note
    assert main(["replay", str(partial), "--check"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "its environment record lacks platform" in err
