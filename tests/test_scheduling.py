"""Real-time scheduling under --realtime (services/scheduling.py): what a process asks for,
what it gets, who asks, and that pacing changes no byte of the recording."""

from __future__ import annotations

import filecmp
import subprocess
import sys

import pytest
from conftest import PAPER, paper_scenario

from flowform.scenario import load_scenario
from flowform_cli.cosim import service_commands
from flowform_cli.runner import run_in_process
from flowform_services.scheduling import REALTIME_PRIORITY, apply_priority

PROBE = ("import os, threading, time; threading.Thread(target=time.sleep, args=(3,), daemon=True).start(); "
         "from flowform_services.scheduling import apply_priority; print(apply_priority({p})); "
         "tasks = [int(t) for t in os.listdir('/proc/self/task')]; "
         "print(all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tasks), "
         "max(os.sched_getparam(t).sched_priority for t in tasks), len(tasks) > 1)")


def test_priority_zero_leaves_the_process_as_it_is():
    assert apply_priority(0) == "normal"


def test_a_process_gets_the_real_time_scheduling_it_reports():
    """Root (or a permitting rtprio limit) gets SCHED_FIFO at the priority on every thread;
    anyone else is told it is not permitted and keeps the normal policy: the text says what
    the kernel says."""
    out = subprocess.run([sys.executable, "-c", PROBE.format(p=7)], capture_output=True, text=True, check=True)
    said, got = out.stdout.splitlines()  # (a thread made before it, as numpy's BLAS workers are: moved too)
    if said == "SCHED_FIFO 7":
        assert got == "True 7 True"
    else:
        assert said == "normal (SCHED_FIFO 7 not permitted)" and got == "False 0 True"


def test_under_realtime_the_processes_on_a_ticks_path_ask_for_it_and_the_logger_does_not(tmp_path):
    scenario = load_scenario(PAPER).with_overrides(followers=4)
    paced = service_commands(PAPER, scenario, tmp_path / "r.mcap", "rt", "tcp/127.0.0.1:7447", None, None, True,
                             10.0, groups=2)
    asks = {name for name, cmd in paced.items()
            if "--rt-priority" in cmd and cmd[cmd.index("--rt-priority") + 1] == str(REALTIME_PRIORITY)}
    assert asks == set(paced) - {"logger"} and "world" in asks and "leader" in asks and len(asks) == 4
    free = service_commands(PAPER, scenario, tmp_path / "f.mcap", "f", "tcp/127.0.0.1:7447", None, None, False, 10.0)
    assert not any("--rt-priority" in cmd for cmd in free.values())


@pytest.mark.slow
def test_a_realtime_run_says_its_scheduling_and_records_the_bytes_of_the_run_in_process(tmp_path):
    out, local = tmp_path / "paced.mcap", tmp_path / "local.mcap"
    run = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(PAPER), "--realtime", "--duration",
                          "1", "--out", str(out), "--run-id", "paced"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr  # the run ends by its time-out (1 s)
    assert "time-out" in run.stdout + run.stderr
    line = next(x for x in run.stderr.splitlines() if x.startswith("realtime: "))
    assert "realtime: 101 ticks" in line and ("under SCHED_FIFO 10 scheduling" in line
                                              or "under normal (SCHED_FIFO 10 not permitted) scheduling" in line)
    run_in_process(paper_scenario(duration=1.0), local, "paced")
    assert filecmp.cmp(out, local, shallow=False)
