"""Recordings: layout, truncation, bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from conftest import paper_scenario

from flowform_cli.runner import run_in_process
from flowform_protocol import topics
from flowform_protocol.recording import RecordingWriter, read_recording

GOLDEN = Path(__file__).resolve().parents[1] / "recordings" / "paper-5s.mcap"


def flowform(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flowform_cli.main", *args], capture_output=True, text=True,
                          timeout=120)


def test_truncated_recording_keeps_every_flushed_second(tmp_path):
    path = tmp_path / "run.mcap"
    run_in_process(paper_scenario(duration=5.0), path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])  # killed mid-write: no summary, no footer
    rec = read_recording(cut)
    assert rec.truncated
    full = read_recording(path)
    # chunks close every second of sim time: a prefix of whole seconds survives
    assert 100 <= rec.ticks < full.ticks and rec.ticks % 100 == 0
    for topic, msgs in rec.messages.items():
        if topic in (topics.EVENTS, topics.PLAN):
            continue
        assert msgs == full.messages[topic][: len(msgs)]
        assert [m["tick"] for m in msgs] == list(range(len(msgs)))
    info = flowform("info", str(cut))
    assert info.returncode == 0 and "INCOMPLETE: file is truncated" in info.stdout
    report = flowform("report", str(cut), "--json")
    assert report.returncode == 1 and '"truncated": true' in report.stdout  # goal not reached in the file


def _rewrite(source, path, last_tick: int, drop_end: bool) -> None:
    """source's ticks 0..last_tick into a whole (finished) file, without its end event if drop_end."""
    from collections import defaultdict

    rec = read_recording(source)
    by_tick = defaultdict(list)
    for topic, msgs in rec.messages.items():
        for m in msgs:
            if m["tick"] <= last_tick and not (drop_end and topic == topics.EVENTS and m["kind"] in topics.END_KINDS):
                by_tick[m["tick"]].append((topic, m))
    writer = RecordingWriter(path, rec.scenario, rec.run_id)
    for tick in sorted(by_tick):
        writer.write_tick(tick, by_tick[tick])
    writer.close()


def test_info_and_report_agree_on_an_aborted_run(tmp_path):
    """A run stopped at tick 300 (the file is whole, but the run never ended) is incomplete for
    info and report alike; the whole golden run is complete for both."""
    aborted = tmp_path / "aborted.mcap"
    _rewrite(GOLDEN, aborted, 300, drop_end=True)
    rec = read_recording(aborted)
    assert not rec.truncated and rec.ticks == 301 and not rec.complete
    info = json.loads(flowform("info", str(aborted), "--json").stdout)
    report = json.loads(flowform("report", str(aborted), "--json").stdout)
    assert info["complete"] is report["complete"] is False
    assert info["incomplete_reason"] == report["incomplete_reason"] == \
        "recording ends before the run did (no end event after 301 ticks)"
    assert report["outcome"] == "incomplete"
    text = flowform("info", str(aborted)).stdout
    assert "301 ticks (3.01 s of sim time), INCOMPLETE: recording ends before the run did" in text
    assert "INCOMPLETE (recording ends before the run did" in flowform("report", str(aborted)).stdout
    assert "/leader/plan                    1 message\n" in text   # one, not "1 messages"

    whole = tmp_path / "whole.mcap"
    _rewrite(GOLDEN, whole, 10**9, drop_end=False)
    for command in ("info", "report"):
        assert json.loads(flowform(command, str(whole), "--json").stdout)["complete"] is True
    assert "complete" in flowform("info", str(whole)).stdout
    assert "INCOMPLETE" not in flowform("report", str(whole)).stdout


def test_not_a_recording_is_one_clear_line(tmp_path):
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"hello, not mcap")
    for command in ("info", "report"):
        out = flowform(command, str(bogus))
        assert out.returncode == 2
        assert out.stderr.count("\n") == 1 and "not an MCAP recording" in out.stderr
        assert "Traceback" not in out.stderr
    missing = flowform("info", str(tmp_path / "missing.mcap"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr


def test_cli_run_reports_and_rejects_bad_flags(tmp_path):
    out = tmp_path / "cli.mcap"
    scenario = tmp_path / "short.yaml"
    import json

    scenario.write_text(json.dumps(paper_scenario(duration=1.0).to_dict()))
    ok = flowform("run", str(scenario), "--bus", "none", "--out", str(out), "--json")
    assert ok.returncode == 1  # a 1 s run times out before the goal: "run failed"
    assert json.loads(ok.stdout)["outcome"] == "timeout"
    bad = flowform("run", str(scenario), "--bus", "none", "--followers", "-1")
    assert bad.returncode == 2 and "--followers" in bad.stderr and bad.stderr.count("\n") == 1
    unknown = flowform("run", str(scenario), "--bus", "carrier-pigeon")
    assert unknown.returncode == 2 and unknown.stderr.count("\n") == 1 and "--bus" in unknown.stderr
    missing = flowform("run", str(tmp_path / "nope.yaml"), "--bus", "none")
    assert missing.returncode == 2 and "nope.yaml" in missing.stderr and "Traceback" not in missing.stderr


def test_a_fault_the_logger_could_not_record_is_written_by_the_launcher(tmp_path):
    """flowform_cli/salvage.py: no file -> the fault at tick 0; a truncated file -> its readable
    ticks (less the last, which a chunk may have cut) and the fault after them, the logger's file
    kept beside it; a recording that holds its end is left alone."""
    from flowform_cli.salvage import SOURCE, partial_path, record_fault

    scenario = paper_scenario(duration=3.0)
    fault = "logger: killed (SIGKILL) at tick 150"
    absent = tmp_path / "absent.mcap"
    assert "tick 0" in record_fault(absent, scenario.to_dict(), "r", fault)
    rec = read_recording(absent)
    assert rec.complete and rec.end_event["message"] == fault and rec.end_event["source"] == SOURCE
    assert not partial_path(absent).exists()

    whole = tmp_path / "whole.mcap"
    run_in_process(scenario, whole)
    before = whole.read_bytes()
    assert record_fault(whole, scenario.to_dict(), "r", fault) == ""
    assert whole.read_bytes() == before and not partial_path(whole).exists()

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(before[: int(len(before) * 0.7)])
    kept = read_recording(cut)
    assert kept.truncated and kept.ticks >= 100
    done = record_fault(cut, scenario.to_dict(), "r", fault)
    assert f"tick {kept.ticks - 1}" in done and partial_path(cut).read_bytes() == before[: int(len(before) * 0.7)]
    rec = read_recording(cut)
    assert rec.complete and rec.end_event["message"] == fault and rec.end_event["tick"] == kept.ticks - 1
    for topic, msgs in rec.messages.items():
        if topic != topics.EVENTS:
            assert msgs == [m for m in kept.messages[topic] if m["tick"] < kept.ticks - 1]
