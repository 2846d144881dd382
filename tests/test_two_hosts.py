"""Two hosts for real: two network namespaces joined by a veth pair, the world and the logger
on one, the leader and the followers on the other, over TCP and over TLS.  The recording
equals the in-process one byte for byte.  Needs root (``ip netns``; CI runs as root and
.ci/run installs iproute2)."""

from __future__ import annotations

import contextlib
import filecmp
import json
import os
import subprocess
import threading
import time
from collections.abc import Iterator

import pytest
from conftest import paper_scenario

from flowform_cli.cosim import run_cosim, service_commands
from flowform_cli.runner import run_in_process
from flowform_protocol.recording import read_recording
from flowform_services.security import DEFAULT_WORLD_HOSTS, issue

pytestmark = [pytest.mark.slow,
              # CI runs as root: there a missing privilege fails the test instead of skipping it.
              pytest.mark.skipif(os.geteuid() != 0 and not os.environ.get("CI"),
                                 reason="network namespaces need root")]

#: The test's own addresses (TEST-NET-1, RFC 5737: documentation only, routed nowhere), on a
#: veth pair that exists only between the test's two namespaces.
WORLD_HOST, ROBOT_HOST = "192.0.2.1", "192.0.2.2"
ENV = {"FLOWFORM_STARTUP_TIMEOUT": "60"}


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@contextlib.contextmanager
def two_hosts() -> Iterator[tuple[str, str]]:
    """Namespaces (world host, robot host), joined by a veth pair; always removed afterwards."""
    tag = f"{os.getpid() % 100000}"
    hosts = (f"ff-world-{tag}", f"ff-robots-{tag}")
    links = (f"ffw{tag}", f"ffr{tag}")
    made: list[str] = []
    try:
        for ns in hosts:
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", links[0], "type", "veth", "peer", "name", links[1])
        for ns, link, address in zip(hosts, links, (WORLD_HOST, ROBOT_HOST), strict=True):
            _ip("link", "set", link, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", link)
            _ip("-n", ns, "link", "set", link, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield hosts
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


def _peers(ns: str, port: int, seen: set[str], stop: threading.Event) -> None:
    """The remote addresses of the TCP connections to the world's port, seen from its namespace."""
    while not stop.is_set():
        out = subprocess.run(["ip", "netns", "exec", ns, "ss", "-tnH", "state", "established", f"( sport = :{port} )"],
                             capture_output=True, text=True, timeout=30).stdout
        seen.update(line.split()[-1].rpartition(":")[0] for line in out.splitlines() if line.strip())
        stop.wait(0.3)


@pytest.mark.parametrize("link", ["tcp", "tls"])
def test_world_and_logger_on_one_host_robots_on_another(tmp_path, link):
    scenario = paper_scenario(duration=3.0)
    scenario_path = tmp_path / "scenario.json"
    scenario_path.write_text(json.dumps(scenario.to_dict()))
    certs = None
    if link == "tls":
        certs = tmp_path / "certs"  # the world's certificate names the address the robots reach it by
        issue(certs, ["world", "logger", "leader", "follower-2", "follower-3"], [*DEFAULT_WORLD_HOSTS, WORLD_HOST])
    port = 7447  # fresh namespaces: the default port is free
    bus, local = tmp_path / "bus.mcap", tmp_path / "local.mcap"
    run_id = f"two-hosts-{link}"
    cmds = service_commands(scenario_path, scenario, bus, run_id, f"{link}/{WORLD_HOST}:{port}", None, None, False,
                            10.0, certs=certs)
    seen: set[str] = set()
    stop = threading.Event()
    with two_hosts() as (world_host, robot_host):
        placed = {name: ["ip", "netns", "exec", world_host if name in ("world", "logger") else robot_host, *cmd]
                  for name, cmd in cmds.items()}
        watcher = threading.Thread(target=_peers, args=(world_host, port, seen, stop), daemon=True)
        watcher.start()
        start = time.perf_counter()
        try:
            result = run_cosim(placed, env=ENV)
        finally:
            stop.set()
            watcher.join(timeout=30)
        wall = time.perf_counter() - start
    assert result.ok, result.errors
    print(f"{link}: {read_recording(bus).ticks} ticks over two namespaces in {wall:.1f} s; peers {sorted(seen)}")
    run_in_process(scenario, local, run_id)
    assert filecmp.cmp(bus, local, shallow=False)
    assert ROBOT_HOST in seen  # the robots' sessions came over the veth pair
    assert not {world_host, robot_host} & set(_namespaces())  # removed


def _namespaces() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=30).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def test_namespaces_are_removed_when_the_run_fails(tmp_path):
    with pytest.raises(RuntimeError), two_hosts() as hosts:
        assert set(hosts) <= set(_namespaces())
        raise RuntimeError("a failing run")
    assert not set(hosts) & set(_namespaces())


def test_nothing_of_the_robot_host_reaches_the_world_but_the_veth_pair(tmp_path):
    """The world host's loopback is its own: the robot host cannot reach 127.0.0.1 of the world
    host, only WORLD_HOST (so the run above really crossed hosts)."""
    with two_hosts() as (world_host, robot_host):
        server = subprocess.Popen(["ip", "netns", "exec", world_host, "python3", "-c",
                                   "import socket,time; s=socket.socket(); s.setsockopt(socket.SOL_SOCKET, "
                                   "socket.SO_REUSEADDR, 1); s.bind(('0.0.0.0', 7448)); s.listen(); time.sleep(20)"])
        try:
            probe = ("import socket,sys; s=socket.socket(); s.settimeout(2); "
                     "print(s.connect_ex((sys.argv[1], 7448)))")
            results = {}
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                for host in (WORLD_HOST, "127.0.0.1"):
                    results[host] = subprocess.run(["ip", "netns", "exec", robot_host, "python3", "-c", probe, host],
                                                   capture_output=True, text=True, timeout=30).stdout.strip()
                if results[WORLD_HOST] == "0":
                    break
                time.sleep(0.2)
            assert results[WORLD_HOST] == "0" and results["127.0.0.1"] != "0", results
        finally:
            server.kill()
            server.wait()
