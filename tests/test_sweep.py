"""``flowform sweep`` on real Dask processes: a LocalCluster of 2 workers, and a scheduler and
two workers started as separate processes on loopback; a worker SIGKILLed mid-sweep, a driver
SIGKILLed and restarted, the same campaign twice, a crashing run, and ``sweep report``.

The campaign is tiny (3 fields x 2 planners, 12 m, tc = 50 ms): each run takes about a second.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from flowform_cli.campaign import Campaign, RunSpec, load_campaign
from flowform_cli.sweep import SweepProgress, sweep

pytestmark = pytest.mark.slow

TINY = {"name": "tiny", "seed": 5, "fields": {"count": 3, "obstacles": [1, 3], "length": 12},
        "set": {"tc": 0.05, "duration": 30, "followers": 1}, "axes": {"leader.planner": ["panel", "apf"]}}
BIN = Path(sys.executable).parent


def campaign_file(tmp_path: Path, data: dict = TINY) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def flowform(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "flowform"), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def table(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted sweep, on an embedded LocalCluster of 2 worker processes."""
    tmp = tmp_path_factory.mktemp("reference")
    out = tmp / "out"
    proc = flowform("sweep", str(campaign_file(tmp)), "--out", str(out), "--workers", "2")
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "6 runs (0 already done), 6 run in" in stdout and "on 2 workers" in stdout and "runs/min" in stdout
    # not a terminal: plain progress lines with the rate and ETA
    assert "sweep: 6/6 runs" in stderr and "ETA" in stderr
    return out


def test_the_table_has_one_row_per_run_with_its_parameters_and_report_keys(reference, tmp_path):
    rows = table(reference)
    campaign = load_campaign(campaign_file(tmp_path))
    assert [r["run_id"] for r in rows] == [r.run_id for r in campaign.runs]
    assert [r["planner"] for r in rows] == ["panel", "apf"] * 3
    for row, run in zip(rows, campaign.runs, strict=True):
        assert int(row["seed"]) == run.params["seed"] and int(row["field_seed"]) == run.params["field_seed"]
        assert row["status"] in ("ok", "failed")
        assert row["goal_reached"] in ("true", "false") and row["outcome"]
        assert float(row["followers.2.max_bearing_estimation_error"]) >= 0.0
    assert any(r["status"] == "ok" for r in rows)


def test_same_campaign_twice_gives_the_same_table_and_a_rerun_skips_every_run(reference, tmp_path):
    out = tmp_path / "again"
    proc = flowform("sweep", str(campaign_file(tmp_path)), "--out", str(out), "--workers", "1", "--quiet")
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    assert (out / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()
    proc = flowform("sweep", str(campaign_file(tmp_path)), "--out", str(out))
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0 and "6 runs (6 already done), 0 run in" in stdout
    assert (out / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()


def test_a_driver_killed_mid_sweep_and_restarted_gives_the_uninterrupted_table(reference, tmp_path):
    out = tmp_path / "killed"
    path = campaign_file(tmp_path)
    proc = flowform("sweep", str(path), "--out", str(out), "--workers", "2", start_new_session=True)
    rows = out / "rows"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and len(list(rows.glob("*.json"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and the cluster it started, at once
    proc.wait(timeout=30)
    done = len(list(rows.glob("*.json")))
    assert 2 <= done < 6, "the kill came too late to interrupt the sweep"
    assert not (out / "results.csv").exists()
    proc = flowform("sweep", str(path), "--out", str(out), "--workers", "2")
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert f"({done} already done), {6 - done} run in" in stdout
    assert (out / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_separate_scheduler_and_two_workers_with_one_killed_mid_sweep(reference, tmp_path):
    """`dask scheduler` and two `dask worker` processes (no nanny, so SIGKILL ends the worker
    for good); one worker is killed once the first rows are in.  Its task runs again on the
    other worker: no row is lost or written twice, and the table is the uninterrupted one."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                           "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                           "--no-dashboard"], stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        out = tmp_path / "cluster"
        driver = flowform("sweep", str(campaign_file(tmp_path)), "--out", str(out), "--scheduler", address)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not list((out / "rows").glob("*.json")):
            time.sleep(0.05)
        procs[1].send_signal(signal.SIGKILL)
        procs[1].wait(timeout=30)
        done_at_kill = len(list((out / "rows").glob("*.json")))
        stdout, stderr = driver.communicate(timeout=300)
        assert driver.returncode == 0, stderr
        assert done_at_kill < 6, "the worker died after the sweep"
        assert "6 runs (0 already done), 6 run in" in stdout and "0 crashed" in stdout
        rows = table(out)
        assert len(rows) == 6 and len({r["run_id"] for r in rows}) == 6
        assert sorted(p.stem for p in (out / "rows").glob("*.json")) == sorted(r["run_id"] for r in rows)
        assert (out / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_crashing_run_is_a_row_and_the_sweep_goes_on(tmp_path):
    """A run whose scenario breaks on the worker (it cannot be expanded so: the expansion checks
    every run) becomes a `crashed` row with its reason; the others finish."""
    campaign = load_campaign(campaign_file(tmp_path))
    runs = campaign.runs[:3]
    broken = RunSpec(1, runs[1].run_id, runs[1].params, {**runs[1].scenario, "tc": "fast"})
    trial = replace(campaign, runs=[runs[0], broken, runs[2]])
    out = tmp_path / "crash"
    summary = sweep(trial, out, workers=2, quiet=True, keep_recordings=True)
    assert summary["crashed"] == 1 and summary["executed"] == 3
    rows = table(out)
    assert [r["status"] == "crashed" for r in rows] == [False, True, False]
    assert "tc: expected a number" in rows[1]["error"]
    # the recordings of the runs that ran can be opened (flowform view reads the same files)
    assert sorted(p.stem for p in (out / "recordings").glob("*.mcap")) == sorted([runs[0].run_id, runs[2].run_id])
    proc = flowform("info", str(out / "recordings" / f"{runs[0].run_id}.mcap"))
    assert proc.wait(timeout=60) == 0
    # rerunning skips the crashed row unless asked to retry it
    assert sweep(trial, out, workers=1, quiet=True)["executed"] == 0
    assert sweep(Campaign(trial.name, trial.seed, trial.path, trial.axes, runs), out, workers=1, quiet=True,
                 retry_crashed=True)["executed"] == 1
    assert [r["status"] == "crashed" for r in table(out)] == [False, False, False]


def test_sweep_report_writes_the_summary_and_the_figures(reference):
    proc = flowform("sweep", "report", str(reference))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    rows = table(reference)
    for planner in ("panel", "apf"):
        n_ok = sum(r["status"] == "ok" for r in rows if r["planner"] == planner)
        assert f"| {planner} | 3 | {100 * n_ok / 3:.1f} % (" in stdout
    for name in ("success_rate", "clearance", "path_length", "failures"):
        data = (reference / "report" / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert (reference / "report" / "summary.md").read_text().count("\n|") >= 3


def test_progress_bar_on_a_terminal_and_plain_lines_otherwise():
    class Tty:
        def __init__(self, tty: bool) -> None:
            self.tty, self.text = tty, ""

        def isatty(self) -> bool:
            return self.tty

        def write(self, s: str) -> None:
            self.text += s

        def flush(self) -> None:
            pass

    for tty in (True, False):
        stream = Tty(tty)
        bar = SweepProgress(40, 10, stream=stream)
        bar.tty = tty
        for k in range(30):
            bar.advance("failed" if k % 10 == 0 else "ok")
        bar.close()
        assert "40/40 runs  3 failed  0 crashed" in stream.text and "ETA" in stream.text
        if tty:
            assert stream.text.startswith("\r[") and "#" * 24 in stream.text
        else:
            assert "\r" not in stream.text and stream.text.count("\n") >= 10
