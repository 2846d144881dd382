"""Live in Foxglove (services/foxglove_live.py): a real WebSocket client (the ``websockets``
package, speaking the Foxglove WebSocket protocol) connects to a running co-simulation,
subscribes, and receives every channel of its recording; clients that misbehave change nothing."""

from __future__ import annotations

import json
import re
import ssl
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, paper_scenario
from mcap.reader import make_reader
from websockets.sync.client import connect

from flowform_cli.cosim import free_port
from flowform_cli.runner import run_in_process
from flowform_services.bus import ServiceError
from flowform_services.foxglove_live import FoxgloveLive, parse_address
from flowform_services.security import Certs, issue

#: foxglove-sdk's server answers HTTP 400 to a client offering only the older subprotocol
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Client:
    """Subscribes to every channel the server advertises; keeps each message's bytes by topic."""

    def __init__(self, url: str, ssl_context: ssl.SSLContext | None = None, server_hostname: str | None = None,
                 timeout: float = 60.0) -> None:
        self.url, self.ssl, self.hostname, self.timeout = url, ssl_context, server_hostname, timeout
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.topics: dict[int, str] = {}
        self.ops: list[str] = []
        self.statuses: list[str] = []
        self.closed = threading.Event()
        self.subscribed = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _connect(self):
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                return connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=2, ssl=self.ssl,
                               server_hostname=self.hostname)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def _run(self) -> None:
        by_subscription: dict[int, int] = {}
        try:
            with self._connect() as ws:
                while True:
                    frame = ws.recv(timeout=self.timeout)
                    if isinstance(frame, str):
                        message = json.loads(frame)
                        self.ops.append(message["op"])
                        if message["op"] == "status":
                            self.statuses.append(message.get("message", ""))
                        if message["op"] == "advertise":
                            subscriptions = []
                            for channel in message["channels"]:
                                self.topics[channel["id"]] = channel["topic"]
                                sid = len(by_subscription) + 1
                                by_subscription[sid] = channel["id"]
                                subscriptions.append({"id": sid, "channelId": channel["id"]})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                            self.subscribed.set()
                    elif frame[0] == 1:  # message data: u32 subscription, u64 log time, payload
                        sid, log_time = struct.unpack_from("<IQ", frame, 1)
                        topic = self.topics[by_subscription[sid]]
                        self.messages.setdefault(topic, []).append((log_time, bytes(frame[13:])))
        except Exception:  # the server closed (the run ended): what came is kept
            pass
        finally:
            self.closed.set()


def _recorded(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def _hostile(url: str, stop: threading.Event) -> None:
    """Connects, subscribes to nonsense, sends junk, leaves; again and again while the run goes."""
    while not stop.is_set():
        try:
            with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=1) as ws:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]}))
                ws.send("not json")
                ws.send(b"\x07junk")
                ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [42]}))
        except Exception:  # refused or closed by the server: that is its right
            pass
        time.sleep(0.1)


@pytest.mark.slow
def test_a_client_receives_every_channel_of_a_bus_run_and_hostile_ones_change_nothing(tmp_path):
    port = free_port()
    url = f"ws://127.0.0.1:{port}"
    client = Client(url)
    stop = threading.Event()
    hostile = threading.Thread(target=_hostile, args=(url, stop), daemon=True)
    hostile.start()
    out = tmp_path / "live.mcap"
    done = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(ROOT / "scenarios" / "paper.yaml"),
                           "--duration", "3", "--out", str(out), "--quiet", "--foxglove", str(port)],
                          capture_output=True, text=True, timeout=300)
    stop.set()
    assert done.returncode in (0, 1), done.stderr  # 1: ended by time-out
    assert client.closed.wait(30) and client.subscribed.is_set()
    recorded = _recorded(out)
    assert set(client.messages) == set(recorded), set(recorded) ^ set(client.messages)  # every channel
    for topic, messages in recorded.items():
        got = client.messages[topic]
        # what the client got is what the file got: a tail of the run if it subscribed late,
        # and the messages written once (map, plan) even then
        assert got and got[-1] == messages[-1], topic
        assert got == messages[-len(got):] or set(got) <= set(messages), topic  # (latched ones: again)
    assert "serverInfo" in client.ops
    # the hostile clients changed nothing: the in-process run's bytes
    local = tmp_path / "local.mcap"
    run_in_process(paper_scenario(duration=3.0), local, "paper-7")
    assert out.read_bytes() == local.read_bytes()


def test_a_client_that_subscribes_late_gets_the_map_and_wss_serves_the_runs_certificate(tmp_path):
    certs = tmp_path / "certs"
    issue(certs, ["world", "logger"])
    port = free_port()
    live = FoxgloveLive(f"127.0.0.1:{port}", "test", Certs(certs))
    try:
        assert live.url == f"wss://127.0.0.1:{port}"
        plan = live.channel("/leader/plan", "json", "flowform.plan", "jsonschema", b"{}")
        clock = live.channel("/clock", "json", "flowform.clock", "jsonschema", b"{}")
        live.log(plan, b'{"tick":0}', 0)  # written before anyone listens
        live.start()
        context = ssl.create_default_context(cafile=str(certs / "ca.crt"))
        client = Client(live.url, context, server_hostname="logger", timeout=10)
        assert client.subscribed.wait(10)
        deadline = time.monotonic() + 10
        while len(client.messages.get("/clock", [])) < 3 and time.monotonic() < deadline:
            live.log(clock, b'{"tick":1}', 10)
            time.sleep(0.05)
    finally:
        live.close()
    assert client.closed.wait(10)
    assert client.messages["/leader/plan"] == [(0, b'{"tick":0}')]
    assert client.messages["/clock"][0] == (10, b'{"tick":1}')


@pytest.mark.parametrize(("text", "cause"), [("x", "expected [HOST:]PORT"), ("host:0", "port in 1..65535"),
                                             (":8765", "expected [HOST:]PORT")])
def test_a_bad_address_is_one_line(text, cause):
    with pytest.raises(ServiceError, match=re.escape(cause)):
        parse_address(text)
    assert parse_address("8765") == ("127.0.0.1", 8765) and parse_address("[::1]:9") == ("::1", 9)


def test_under_certs_the_viewer_port_is_refused_off_loopback(tmp_path):
    done = subprocess.run([sys.executable, "-m", "flowform_cli.main", "run", str(ROOT / "scenarios" / "paper.yaml"),
                           "--duration", "1", "--secure", "--foxglove", "0.0.0.0:8765", "--out",
                           str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "loopback only" in done.stderr and not (tmp_path / "x.mcap").exists()
    logger = subprocess.run([sys.executable, "-m", "flowform_services.logger", "--certs", str(tmp_path),
                             "--foxglove", "10.1.2.3:8765", "--out", str(tmp_path / "y.mcap")],
                            capture_output=True, text=True, timeout=60)
    assert logger.returncode == 2 and "loopback only" in logger.stderr
