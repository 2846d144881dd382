"""A rogue Zenoh session, run as its own process by tests/test_secure_run.py: it tries every
attack of a foreign session on a run and writes what it achieved as JSON to --report.

    python tests/rogue.py --connect tls/127.0.0.1:PORT --run-id ID --report OUT.json
        [--certs DIR --identity NAME]   # a certificate (valid, or of another CA)
        [--ca FILE]                     # no certificate of its own, but it trusts the run's CA

The attacks (each repeated while the run goes on): read the scenario; answer the follower-index
claim (a queryable that hands out robot 2, which is taken); a forged output frame of robot 2;
a NaN command of the leader; a forged and a garbage /world/log frame; a forged shutdown; a
forged logger acknowledgement; a forged liveliness token of follower 2 that then leaves.
It waits (at most --for seconds) until the world's port accepts TCP connections and goes on
until the port closes (the world has ended), so it is there for the whole run.
"""

from __future__ import annotations

import argparse
import json
import socket
import time
from pathlib import Path

import zenoh

from flowform_protocol import frames
from flowform_services.bus import zenoh_config
from flowform_services.security import Certs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--for", dest="seconds", type=float, default=90.0)
    parser.add_argument("--certs", type=Path)
    parser.add_argument("--identity")
    parser.add_argument("--ca", type=Path)
    args = parser.parse_args()
    p = f"flowform/{args.run_id}"
    report: dict = {"open_attempts": 0, "connected": False, "scenario_read": False, "claims_answered": 0,
                    "ticks_seen": 0, "attacks": 0, "errors": []}
    deadline = time.monotonic() + args.seconds
    host, _, port = args.connect.partition("/")[2].rpartition(":")

    def world_listens() -> bool:
        with socket.socket() as sock:
            sock.settimeout(1.0)
            return sock.connect_ex((host, int(port))) == 0

    while not world_listens() and time.monotonic() < deadline:
        time.sleep(0.1)

    def config() -> zenoh.Config:
        if args.certs:
            return zenoh_config("client", connect=[args.connect], certs=Certs(args.certs), identity=args.identity)
        cfg = zenoh_config("client", connect=[args.connect])
        if args.ca:
            cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(args.ca.resolve())))
        return cfg

    session = None
    while session is None and time.monotonic() < deadline and world_listens():
        report["open_attempts"] += 1
        try:
            session = zenoh.open(config())
        except zenoh.ZError as exc:
            report["errors"] = [str(exc).splitlines()[0][:120]]
            time.sleep(0.2)
    if session is None:
        args.report.write_text(json.dumps(report))
        return
    report["connected"] = True
    ticks: list[int] = []

    def on_log(sample: zenoh.Sample) -> None:  # only a certificate that may read /world/log sees ticks
        if b"/robot/*/pose" in sample.payload.to_bytes():  # the world's frames (poses as a packed record);
            # its own forged ones come back too
            ticks.append(1)

    def answer_claim(query: zenoh.Query) -> None:
        report["claims_answered"] += 1
        query.reply(f"{p}/control/claim", json.dumps({"index": 2, "count": 1}).encode())

    entities = [session.declare_subscriber(f"{p}/world/log", on_log),
                session.declare_queryable(f"{p}/control/claim", answer_claim)]
    token = None
    try:
        while time.monotonic() < deadline and world_listens():
            for reply in session.get(f"{p}/control/scenario", timeout=0.3):
                if reply.ok is not None and b'"name"' in reply.ok.payload.to_bytes():
                    report["scenario_read"] = True
            tick = len(ticks)
            rid = args.run_id.encode()  # well-formed frames (protocol/frames.py): only access control stops them
            session.put(f"{p}/robot/2/out", frames.encode([("/robot/2/cmd", b'{"run_id":"%s","tick":%d,"v":5.0,'
                                                                            b'"omega":1.0}' % (rid, tick))]))
            session.put(f"{p}/robot/1/out", frames.encode([("/robot/1/cmd", b'{"run_id":"%s","tick":%d,"v":NaN,'
                                                                            b'"omega":0.0,"status":"running"}'
                                                            % (rid, tick))]))
            clock = b'{"run_id":"%s","tick":%d,"t":0.0}' % (rid, tick)
            session.put(f"{p}/world/log", frames.encode([("/clock", clock)]))
            session.put(f"{p}/world/log", b"\xff\x00 garbage")
            session.put(f"{p}/control/logged", json.dumps({"tick": 10**6}).encode())
            if token is None:
                token = session.liveliness().declare_token(f"{p}/alive/follower-2")
            else:  # the forged follower 2 leaves: the world would see a follower die
                token.undeclare()
                token = None
            if tick > 20 or report["attacks"] > 10:  # mid-run: a forged end of the run
                session.put(f"{p}/control/shutdown", json.dumps({"ok": True, "reason": "forged"}).encode())
            report["attacks"] += 1
            time.sleep(0.1)
        report["ticks_seen"] = len(ticks)
    finally:
        if token is not None:
            token.undeclare()
        for entity in entities:
            entity.undeclare()
        session.close()
        args.report.write_text(json.dumps(report))


if __name__ == "__main__":
    main()
