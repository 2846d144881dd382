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
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from flowform.scenario import Scenario
from flowform_protocol import topics


@dataclass
class CosimResult:
    ok: bool
    errors: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    wall_time: float = 0.0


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
    certificate folder (``endpoint`` is tls/)."""
    def service(name: str) -> list[str]:
        return [sys.executable, "-m", f"flowform_services.{name}"]

    common = ["--run-id", run_id, "--tick-timeout", str(tick_timeout)] + (["--certs", str(certs)] if certs else [])
    world = service("world") + ["--scenario", str(scenario_path), "--listen", endpoint, "--progress"] + common
    if seed is not None:
        world += ["--seed", str(seed)]
    if followers is not None:
        world += ["--followers", str(followers)]
    if duration is not None:
        world += ["--duration", repr(duration)]
    if realtime:
        world.append("--realtime")
    if late_join:
        world += ["--late-join", str(late_join)]
    client = ["--connect", endpoint] + common
    cmds = {"world": world,
            "logger": service("logger") + ["--out", str(out)] + (["--view", view] if view else []) + client,
            "leader": service("leader") + client}
    for robots in follower_groups(scenario.n_robots - (late_join or 0), groups):
        cmds[topics.group_service_name(robots)] = (service("follower") + ["--index", topics.group_stream(robots)]
                                                   + client)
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
              grace: float = 10.0, expendable: frozenset[str] = frozenset()) -> CosimResult:
    """Run the processes to the end; ``progress(tick, wall)`` is fed from the world.  A process
    in ``expendable`` that fails does not stop the others (followers, when the world re-links
    the cascade around a lost one: formation.on_loss)."""
    start = time.perf_counter()
    procs: dict[str, subprocess.Popen] = {}
    summary: dict = {}
    env = {**os.environ, **(env or {})}

    def read_world(stream) -> None:
        for line in stream:
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "done" in msg:
                summary.update(msg)
            elif progress is not None:
                progress(msg["tick"], msg["wall"])

    # stderr to files, never a pipe that could fill; closed below
    logs = {name: tempfile.TemporaryFile(mode="w+") for name in commands}  # noqa: SIM115
    try:
        for name, cmd in commands.items():
            procs[name] = subprocess.Popen(cmd, stdout=subprocess.PIPE if name == "world" else subprocess.DEVNULL,
                                           stderr=logs[name], text=True, env=env, start_new_session=True)
            if name == "world":
                reader = threading.Thread(target=read_world, args=(procs[name].stdout,), daemon=True)
                reader.start()
        failed_at: float | None = None
        while True:
            codes = {name: p.poll() for name, p in procs.items()}
            if all(c is not None for c in codes.values()):
                break
            if failed_at is None and any(c not in (None, 0) for n, c in codes.items() if n not in expendable):
                failed_at = time.monotonic()  # give the others a moment to record and close
            if failed_at is not None and time.monotonic() - failed_at > grace:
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
        _stop_all(procs, grace)
    errors = []
    for name, p in procs.items():
        logs[name].seek(0)
        lines = logs[name].read().strip().splitlines()
        logs[name].close()
        if p.returncode not in (0, None) and name not in expendable:
            errors.append(lines[-1] if lines else f"{name}: exited with code {p.returncode}")
    ok = all(p.returncode == 0 for name, p in procs.items() if name not in expendable)
    return CosimResult(ok, errors, summary, time.perf_counter() - start)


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
