"""The fuzz harness's fault path: seeded SIGKILL and SIGSTOP trials on a running run.

Each trial starts a real run (one process per service, loopback, ``flowform run``'s own
launcher), picks a service (world, logger, leader, a follower) and a moment (in start-up,
a random fraction of a second after launch, or at a random tick of the run), and sends it
SIGKILL or SIGSTOP.  It then checks what the issue asks of every fault:

- detected: the launcher saw the run fail within 2 s of a kill, within the tick timeout of a
  stop (``CosimResult.failed_at`` minus the moment of the signal);
- named: the first error line names the service and a tick;
- no process of the run is left (``pgrep -f "--run-id <id>"``);
- a readable recording (``read_recording``) that holds the fault, naming the service (written
  by the logger or, when the logger itself failed, by the launcher: flowform_cli/salvage.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from flowform.scenario import Scenario, load_scenario
from flowform_cli.cosim import CosimResult, free_port, run_cosim, service_commands
from flowform_cli.salvage import record_fault
from flowform_protocol import topics

SERVICES = ("world", "logger", "leader", "follower-2", "follower-3")


@dataclass
class Trial:
    number: int
    service: str
    sig: str
    moment: str  # "start-up +0.40 s" or "tick 312"
    detected_s: float | None
    error: str
    named: bool
    leftover: list[int]
    recording: str  # "readable, fault recorded ..." / "readable" / "absent (named)" / "absent" / "unreadable: ..."
    limit: float = 2.0  # s: detection within this (2 s for a kill, the tick timeout for a stop)

    @property
    def ok(self) -> bool:
        return (self.detected_s is not None and self.detected_s <= self.limit and self.named and not self.leftover
                and self.recording.startswith("readable") and f"naming {self.service}" in self.recording)

    def line(self) -> str:
        took = "not detected" if self.detected_s is None else f"{self.detected_s:.2f} s"
        return (f"trial {self.number}: {self.sig} {self.service} at {self.moment}: {took}; "
                f"{'named' if self.named else 'NOT named'}: {self.error[:140]!r}; "
                f"left behind {self.leftover or 'none'}; recording {self.recording}")


def _pids(run_id: str) -> dict[str, int]:
    """The run's processes by service name, from their command lines."""
    out = subprocess.run(["pgrep", "-af", "--", f"--run-id {run_id}"], capture_output=True, text=True).stdout
    pids = {}
    for line in out.splitlines():
        pid, _, cmd = line.partition(" ")
        for name in ("world", "logger", "leader"):
            if f"flowform_services.{name} " in cmd:
                pids[name] = int(pid)
        if "flowform_services.follower " in cmd and "--index " in cmd:
            pids["follower-" + cmd.split("--index ")[1].split()[0]] = int(pid)
    return pids


def run_trial(number: int, rng: random.Random, work: Path, scenario: Scenario, scenario_path: Path,
              tick_timeout: float, sig: signal.Signals | None = None, service: str | None = None,
              startup: bool | None = None) -> Trial:
    sig = sig or rng.choice([signal.SIGKILL, signal.SIGSTOP])
    service = service or rng.choice(SERVICES)
    startup = rng.random() < 0.3 if startup is None else startup
    target_tick = rng.randint(1, max(2, scenario.max_ticks - 300))
    delay = rng.uniform(0.0, 6.0)  # s after the process appears: imports, joining, the scenario, tick 0
    run_id = f"fault-{number}-{rng.randrange(10**6)}-{os.getpid()}"  # two harnesses at once never share one
    out = work / f"{run_id}.mcap"
    out.unlink(missing_ok=True)
    commands = service_commands(scenario_path, scenario, out, run_id, f"tcp/127.0.0.1:{free_port()}", None, None,
                                False, tick_timeout)
    commands["logger"].append("--force")
    tick = [-1]
    holder: dict[str, CosimResult] = {}
    thread = threading.Thread(target=lambda: holder.update(
        r=run_cosim(commands, progress=lambda k, _w: tick.__setitem__(0, k), stall=tick_timeout)))
    thread.start()
    signalled_at, moment, victim, seen = None, "", None, None
    while thread.is_alive() and signalled_at is None:
        pid = _pids(run_id).get(service)
        if pid is not None and seen is None:
            seen = time.monotonic()  # start-up: a moment after the victim's process is there
        ready = (seen is not None and time.monotonic() - seen >= delay) if startup else tick[0] >= target_tick
        if pid is not None and ready:
            victim = pid
            try:
                subprocess.run(["kill", f"-{sig.name[3:]}", str(pid)], check=True, capture_output=True)
            except subprocess.CalledProcessError:
                break
            signalled_at = time.monotonic()
            moment = (f"start-up +{signalled_at - seen:.2f} s ({'before tick 0' if tick[0] < 0 else f'tick {tick[0]}'})"
                      if startup else f"tick {tick[0]}")
        time.sleep(0.005 if startup else 0.02)
    thread.join(timeout=120)
    if victim is not None and sig == signal.SIGSTOP:  # whatever the launcher did, never leave one stopped
        subprocess.run(["kill", "-CONT", str(victim)], capture_output=True)
    thread.join()
    time.sleep(0.3)
    result = holder["r"]
    if not result.ok and result.errors:  # as `flowform run` does: the fault into the recording
        with contextlib.suppress(OSError):  # unwritable: the check below says the recording is absent
            record_fault(out, scenario.to_dict(), run_id, result.errors[0])
    leftover = sorted(_pids(run_id).values())
    error = result.errors[0] if result.errors else ("(ok)" if result.ok else "(no error line)")
    if signalled_at is None:
        return Trial(number, service, sig.name, "never (the run ended first)", None, error, False, leftover, "-")
    detected = None if result.failed_at is None else max(0.0, result.failed_at - signalled_at)
    named = service in error and " tick " in error
    return Trial(number, service, sig.name, moment, detected, error, named, leftover, _recording(out, service, result),
                 2.0 if sig == signal.SIGKILL else tick_timeout)


def _recording(out: Path, service: str, result: CosimResult) -> str:
    from flowform_protocol.recording import RecordingError, read_recording

    if not out.exists():
        said = any("start-up" in line for line in result.errors)  # the run failed before the logger opened it
        return "absent (named)" if said else "absent"
    try:
        rec = read_recording(out)
    except RecordingError as exc:
        return f"unreadable: {str(exc)[:100]}"
    faults = [e for e in rec.messages.get(topics.EVENTS, []) if e["kind"] == "fault"]
    state = "readable, truncated" if rec.truncated else "readable"
    if faults:
        message = faults[-1]["message"]
        state += f", fault recorded ({'naming ' + service if service in message else repr(message[:80])})"
    return state + f", {rec.ticks} ticks"


def fuzz_faults(kills: int, stops: int, seed: int, work: Path, tick_timeout: float = 3.0,
                duration: float = 20.0) -> list[Trial]:
    """``kills`` SIGKILL and ``stops`` SIGSTOP trials, services and moments drawn from ``seed``."""
    rng = random.Random(seed)
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml").with_overrides(
        duration=duration)
    work.mkdir(parents=True, exist_ok=True)
    path = work / "faults-scenario.json"
    path.write_text(json.dumps(scenario.to_dict()))
    plan = [signal.SIGKILL] * kills + [signal.SIGSTOP] * stops
    rng.shuffle(plan)
    services = [SERVICES[i % len(SERVICES)] for i in range(len(plan))]  # every service, in turn
    rng.shuffle(services)
    return [run_trial(k, rng, work, scenario, path, tick_timeout, sig, service)
            for k, (sig, service) in enumerate(zip(plan, services, strict=True), start=1)]


def summary(trials: list[Trial], tick_timeout: float) -> str:
    lines = []
    for sig, limit in (("SIGKILL", 2.0), ("SIGSTOP", tick_timeout)):
        of = [t for t in trials if t.sig == sig]
        if not of:
            continue
        times = sorted(t.detected_s for t in of if t.detected_s is not None)
        worst = f"{times[-1]:.2f} s" if times else "-"
        median = f"{times[len(times) // 2]:.2f} s" if times else "-"
        lines.append(f"{sig}: {sum(t.ok for t in of)}/{len(of)} trials pass (detected within {limit:g} s, service "
                     f"and tick named, no process left, a readable recording holding the fault); detection "
                     f"worst {worst}, median {median}; fault in the recording "
                     f"{sum('fault recorded' in t.recording for t in of)}/{len(of)}")
    return "\n".join(lines)
