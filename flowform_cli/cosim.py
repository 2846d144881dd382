"""``flowform run --bus zenoh``: every service as its own process, over a real Zenoh bus.

Starts the world (router, listening on a free loopback port), the logger, the leader and one
follower process per follower; shows the world's progress; waits for the end.  If any process
fails, the others are stopped (the world first records a fault event and the logger closes the
file), and no process is left behind.  Ctrl-C stops them all the same way.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from flowform.follower_batch import warm_kernels
from flowform.scenario import Scenario
from flowform_protocol import topics
from flowform_services.scheduling import REALTIME_PRIORITY


@dataclass
class CosimResult:
    ok: bool
    errors: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    wall_time: float = 0.0
    stderr: dict[str, str] = field(default_factory=dict)  # every process's whole stderr
    failed_at: float | None = None  # time.monotonic() when the launcher first saw a fault


#: Listening ports are drawn below the kernel's ephemeral range (32768-60999 on Linux): a port
#: from bind(0) sits in that range, and until the world listens on it, the clients' own
#: connection attempts (each from an ephemeral port) could take it first.
LISTEN_PORTS = range(20000, 32000)
_next_port = 0


def free_port() -> int:
    """A loopback TCP port that is free now, outside the ephemeral range (scanned from an
    offset of this process's id, so concurrent launchers start apart)."""
    global _next_port
    start = os.getpid() * 7919 + _next_port
    for k in range(len(LISTEN_PORTS)):
        port = LISTEN_PORTS[(start + k) % len(LISTEN_PORTS)]
        _next_port += 1  # a second call picks another port even before the first is bound
        with socket.socket() as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError("no free TCP port on 127.0.0.1 in 20000-31999")


def service_commands(scenario_path: Path, scenario: Scenario, out: Path, run_id: str, endpoint: str,
                     seed: int | None, followers: int | None, realtime: bool,
                     tick_timeout: float, duration: float | None = None,
                     view: str | None = None, groups: int | None = None,
                     late_join: int | None = None, certs: Path | None = None) -> dict[str, list[str]]:
    """Command line of every process, world first; ``groups``: host the followers in that
    many processes (consecutive ranges of indices, as even as can be) instead of one each;
    ``late_join``: the world starts without the last K followers, and none is launched for
    them (processes started later join); ``certs``: TLS and access control with that
    certificate folder (``endpoint`` is tls/).

    The followers' compiled kernels are loaded here once (compiled on a machine's first run:
    FollowerBatch.warm), so that the follower processes find them in the cache instead of
    each compiling them at once."""
    warm_kernels(scenario)

    def service(name: str) -> list[str]:
        return [sys.executable, "-m", f"flowform_services.{name}"]

    common = ["--run-id", run_id, "--tick-timeout", str(tick_timeout)] + (["--certs", str(certs)] if certs else [])
    world = (service("world") + ["--scenario", str(scenario_path), "--listen", endpoint, "--progress", "--supervised"]
             + common)
    if seed is not None:
        world += ["--seed", str(seed)]
    if followers is not None:
        world += ["--followers", str(followers)]
    if duration is not None:
        world += ["--duration", repr(duration)]
    # paced by the wall clock: the processes on a tick's path ask for real-time scheduling
    # (flowform_services/scheduling.py; the logger stays normal)
    paced = ["--rt-priority", str(REALTIME_PRIORITY)] if realtime else []
    if realtime:
        world += ["--realtime", *paced]
    if late_join:
        world += ["--late-join", str(late_join)]
    client = ["--connect", endpoint] + common
    cmds = {"world": world,
            "logger": service("logger") + ["--out", str(out)] + (["--view", view] if view else []) + client,
            "leader": service("leader") + client + paced}
    for robots in follower_groups(scenario.n_robots - (late_join or 0), groups):
        cmds[topics.group_service_name(robots)] = (service("follower") + ["--index", topics.group_stream(robots)]
                                                   + client + paced)
    return cmds


def service_names(n_robots: int, groups: int | None = None) -> list[str]:
    """The services of a run, world first: the names of :func:`service_commands`."""
    return ["world", "logger", "leader"] + [topics.group_service_name(g) for g in follower_groups(n_robots, groups)]


def follower_groups(n_robots: int, groups: int | None) -> list[list[int]]:
    """Followers 2..n split into ``groups`` consecutive ranges whose sizes differ by at most
    one (None: one follower each)."""
    followers = list(range(2, n_robots + 1))
    if groups is None:
        return [[i] for i in followers]
    size, extra = divmod(len(followers), groups)
    out, start = [], 0
    for g in range(groups):
        end = start + size + (1 if g < extra else 0)
        out.append(followers[start:end])
        start = end
    return [g for g in out if g]


def run_cosim(commands: dict[str, list[str]], progress=None, env: dict | None = None,
              grace: float = 10.0, expendable: frozenset[str] = frozenset(),
              stall: float | None = None) -> CosimResult:
    """Run the processes to the end; ``progress(tick, wall)`` is fed from the world.  A process
    in ``expendable`` that fails does not stop the others (followers, when the world re-links
    the cascade around a lost one: formation.on_loss).

    The launcher sees what no service can: a process killed by a signal (at once), or one
    stopped for more than half of ``stall`` seconds (the tick timeout), even in start-up.  It tells the world (which was
    started with --supervised: one line on its stdin), so the world records the fault with its
    tick, and names that process first in ``errors``: "follower-3: killed (SIGKILL) at tick 57".
    A stopped process is killed once reported; no process is left behind."""
    start = time.perf_counter()
    procs: dict[str, subprocess.Popen] = {}
    summary: dict = {}
    last_tick = [-1]
    env = {**os.environ, **(env or {})}

    def read_world(stream) -> None:
        for line in stream:
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(msg, dict):
                continue
            if "done" in msg:
                summary.update(msg)
            elif "tick" in msg:
                last_tick[0] = msg["tick"]
                if progress is not None:
                    progress(msg["tick"], msg["wall"])

    causes: dict[str, str] = {}  # process -> what the launcher saw, in the order seen
    stopped_since: dict[str, float] = {}

    def tell_world(name: str, what: str) -> None:
        causes[name] = f"{name}: {what}"
        world = procs.get("world")
        if name != "world" and world is not None and world.poll() is None and world.stdin is not None:
            with contextlib.suppress(OSError, ValueError):
                world.stdin.write(f"{name} {what}\n")
                world.stdin.flush()

    # stderr to files, never a pipe that could fill; closed below
    logs = {name: tempfile.TemporaryFile(mode="w+") for name in commands}  # noqa: SIM115
    failed_at: float | None = None
    try:
        for name, cmd in commands.items():
            procs[name] = subprocess.Popen(cmd, stdout=subprocess.PIPE if name == "world" else subprocess.DEVNULL,
                                           stdin=subprocess.PIPE if name == "world" else subprocess.DEVNULL,
                                           stderr=logs[name], text=True, env=env, start_new_session=True)
            if name == "world":
                reader = threading.Thread(target=read_world, args=(procs[name].stdout,), daemon=True)
                reader.start()
        while True:
            codes = {name: p.poll() for name, p in procs.items()}
            if all(c is not None for c in codes.values()):
                break
            now = time.monotonic()
            for name, code in codes.items():
                if code is not None and code < 0 and name not in causes:
                    tell_world(name, f"killed ({_signal_name(-code)})")
                elif (code not in (None, 0) and last_tick[0] < 0 and name != "world" and name not in causes
                      and name not in expendable and codes.get("world") is None):
                    # failed in start-up (the world cannot know a process that never joined): its reason
                    logs[name].seek(0)
                    lines = logs[name].read().strip().splitlines()
                    reason = lines[-1].removeprefix(f"{name}: ") if lines else f"exited with code {code}"
                    tell_world(name, f"failed in start-up: {reason}"[:300])
                if code is None and stall is not None:
                    if _stopped(procs[name].pid):
                        stopped_since.setdefault(name, now)
                        if now - stopped_since[name] > stall / 2 and name not in causes:
                            tell_world(name, f"stopped (SIGSTOP) for {now - stopped_since[name]:.1f} s")
                            procs[name].kill()  # a stopped process would never leave by itself
                    else:
                        stopped_since.pop(name, None)
            failing = (any(n not in expendable for n in causes)
                       or any(c not in (None, 0) for n, c in codes.items() if n not in expendable))
            if failed_at is None and failing:
                failed_at = now  # give the others a moment to record and close
            world_gone = codes.get("world") is not None
            others_gone = all(c is not None for n, c in codes.items() if n != "world")
            # the world leads the shutdown; without it (or when it alone is left) there is none
            wait = grace if not (world_gone or others_gone) else min(grace, 3.0)
            if failed_at is not None and now - failed_at > wait:
                break
            time.sleep(0.05)
    except KeyboardInterrupt:
        # The world first: it records the interruption as a fault event and shuts the run down
        # (the logger writes what it holds and closes the file); then whatever is left.
        world = procs.get("world")
        if world is not None and world.poll() is None:
            world.send_signal(signal.SIGINT)
            _wait_all({"world": world}, grace)
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        _wait_all(procs, grace)
        raise
    finally:
        for name, p in procs.items():
            if p.poll() is None and _stopped(p.pid):  # hung: named as such, and killed (a stop defers SIGTERM)
                causes.setdefault(name, f"{name}: stopped (SIGSTOP)")
                p.kill()
        _stop_all(procs, grace)
    lines_of = {}
    for name in procs:
        logs[name].seek(0)
        lines_of[name] = logs[name].read().strip().splitlines()
        logs[name].close()
    errors = [_with_tick(cause, lines_of, last_tick[0]) for cause in causes.values()]
    for name, p in procs.items():
        lines = lines_of[name]
        if p.returncode not in (0, None) and name not in expendable and name not in causes:
            line = lines[-1] if lines else f"{name}: exited with code {p.returncode}"
            if line not in errors:
                errors.append(line)
    # a lost follower the world re-linked around (expendable) does not fail the run
    ok = (set(causes) <= expendable and all(p.returncode == 0 for name, p in procs.items() if name not in expendable))
    if ok:
        errors = []
    return CosimResult(ok, errors, summary, time.perf_counter() - start,
                       {name: "\n".join(lines) for name, lines in lines_of.items()}, failed_at)


_TICK = re.compile(r"\b(at|for|after) tick (-?\d+)")


def _with_tick(cause: str, lines_of: dict[str, list[str]], progress_tick: int) -> str:
    """``cause`` with the tick it happened at: the one the world's fault line names (it saw the
    same fault), else the logger's or a robot's "after tick k" plus one, else the world's
    last progress line; a fault before any tick is at start-up."""
    for name in ["world", "logger"] + [n for n in lines_of if n not in ("world", "logger")]:
        for line in reversed(lines_of.get(name, [])[-3:]):
            found = _TICK.findall(line)
            if found:
                word, tick = found[-1]
                k = int(tick) + (1 if word == "after" else 0)
                startup = "(start-up)" in line or progress_tick < 0  # no tick has begun
                return f"{cause} at tick {max(k, 0)}" + (" (start-up)" if startup and k <= 0 else "")
    if progress_tick >= 0:
        return f"{cause} after tick {progress_tick}"
    return f"{cause} at tick 0 (start-up)"


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _stopped(pid: int) -> bool:
    """Whether the process is stopped (SIGSTOP: state T in /proc/<pid>/stat)."""
    try:
        with open(f"/proc/{pid}/stat") as stream:
            return stream.read().rpartition(")")[2].split()[0] in ("T", "t")
    except (OSError, IndexError):
        return False


def _wait_all(procs: dict[str, subprocess.Popen], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    for p in procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(0.0, deadline - time.monotonic()))


def _stop_all(procs: dict[str, subprocess.Popen], grace: float) -> None:
    """Terminate what still runs (SIGTERM lets services close files), then kill."""
    for p in procs.values():
        if p.poll() is None:
            p.terminate()
    _wait_all(procs, grace)
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()
