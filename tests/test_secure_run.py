"""A ``--secure`` run under attack: rogue Zenoh sessions, each its own process (tests/rogue.py),
with no certificate, with one of another CA, and with valid certificates of participants
that own none of the keys they attack.  The recording stays byte for byte the clean run's."""

from __future__ import annotations

import filecmp
import json
import sys
from pathlib import Path

import pytest
from conftest import paper_scenario

from flowform_cli.cosim import free_port, run_cosim, service_commands
from flowform_cli.runner import run_in_process
from flowform_services.security import issue

pytestmark = pytest.mark.slow
ROGUE = Path(__file__).resolve().parent / "rogue.py"
RUN_ID = "secure"
#: Start-up may take long on a loaded machine (the world's pre-flight, five processes or more).
ENV = {"FLOWFORM_STARTUP_TIMEOUT": "60"}


def _commands(tmp_path: Path, out: Path, endpoint: str, certs: Path | None) -> dict[str, list[str]]:
    """The run's services; the followers as scaled replicas (no --index: each claims its index
    from the world, so answering the claim is an attack that could matter), started 1.5 s late
    so that the rogues are up before they ask.  Which replica gets which index does not change
    the recording."""
    scenario_path = tmp_path / "scenario.json"
    scenario_path.write_text(json.dumps(paper_scenario(duration=3.0).to_dict()))
    scenario = paper_scenario(duration=3.0)
    cmds = service_commands(scenario_path, scenario, out, RUN_ID, endpoint, None, None, False, 10.0, certs=certs)
    for name in ("follower-2", "follower-3"):
        cmd = cmds.pop(name)
        at = cmd.index("--index")
        cmds[f"replica-{name}"] = ["sh", "-c", 'sleep 1.5; exec "$@"', "sh", *cmd[:at], *cmd[at + 2:]]
    return cmds


def _rogue(endpoint: str, report: Path, *options: str) -> list[str]:
    return [sys.executable, str(ROGUE), "--connect", endpoint, "--run-id", RUN_ID, "--report", str(report), *options]


def _with_rogues(cmds: dict[str, list[str]], rogues: dict[str, list[str]]) -> dict[str, list[str]]:
    world = {"world": cmds.pop("world")}
    return {**world, **rogues, **cmds}  # the rogues right after the world: before anyone else


def test_rogue_sessions_leave_a_secure_run_byte_identical(tmp_path):
    certs, other = tmp_path / "certs", tmp_path / "other-ca"
    issue(certs, ["world", "logger", "leader", "follower", "viewer", "operator"])
    issue(other, ["viewer"])  # a participant's name, from another CA
    clean, attacked, local = tmp_path / "clean.mcap", tmp_path / "attacked.mcap", tmp_path / "local.mcap"

    endpoint = f"tls/127.0.0.1:{free_port()}"
    result = run_cosim(_commands(tmp_path, clean, endpoint, certs), env=ENV)
    assert result.ok, result.errors

    endpoint = f"tls/127.0.0.1:{free_port()}"
    reports = {name: tmp_path / f"{name}.json" for name in ("no-cert", "other-ca", "viewer", "operator")}
    rogues = {"rogue-no-cert": _rogue(endpoint, reports["no-cert"], "--ca", str(certs / "ca.crt")),
              "rogue-other-ca": _rogue(endpoint, reports["other-ca"], "--certs", str(other), "--identity", "viewer"),
              "rogue-viewer": _rogue(endpoint, reports["viewer"], "--certs", str(certs), "--identity", "viewer"),
              "rogue-operator": _rogue(endpoint, reports["operator"], "--certs", str(certs), "--identity", "operator")}
    result = run_cosim(_with_rogues(_commands(tmp_path, attacked, endpoint, certs), rogues),
                       expendable=frozenset(rogues), env=ENV)
    assert result.ok, result.errors
    got = {name: json.loads(path.read_text()) for name, path in reports.items()}

    run_in_process(paper_scenario(duration=3.0), local, RUN_ID)
    assert filecmp.cmp(attacked, clean, shallow=False)
    assert filecmp.cmp(clean, local, shallow=False)
    print(json.dumps(got))  # the figures the README quotes (pytest -s)
    for name in ("no-cert", "other-ca"):  # tried again and again while the world listened, never had a link
        assert not got[name]["connected"] and got[name]["open_attempts"] >= 2, got[name]
    viewer, operator = got["viewer"], got["operator"]
    # the viewer's certificate may read the log and the scenario: it watched the whole run while it attacked
    assert viewer["connected"] and viewer["ticks_seen"] > 100 and viewer["scenario_read"], viewer
    assert viewer["attacks"] >= 20 and viewer["claims_answered"] == 0, viewer
    # the operator's may only ask control/formation: not even the scenario
    assert operator["connected"] and not operator["scenario_read"] and operator["ticks_seen"] == 0, operator
    assert operator["attacks"] >= 20 and operator["claims_answered"] == 0, operator


def test_without_secure_the_same_rogue_has_a_link_and_reads_the_scenario(tmp_path):
    """The same rogue against a run without --secure: it has a link and reads the scenario.
    (What its forgeries do to that run is not asserted: which of them the run can tell apart
    is the frame checks' business.  Here, once, a forged shutdown ended it at tick 0.)"""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    report = tmp_path / "plain.json"
    rogues = {"rogue": _rogue(endpoint, report)}
    result = run_cosim(_with_rogues(_commands(tmp_path, tmp_path / "plain.mcap", endpoint, None), rogues),
                       expendable=frozenset(rogues), grace=5.0, env=ENV)
    got = json.loads(report.read_text())
    print(json.dumps(got), result.ok, result.errors[:1])
    assert got["connected"] and got["scenario_read"] and got["attacks"] > 0, got


def test_run_secure_makes_certificates_for_the_run_and_removes_them(tmp_path, capsys, monkeypatch):
    import tempfile

    from flowform_cli.main import main

    monkeypatch.setenv("FLOWFORM_STARTUP_TIMEOUT", "60")
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps(paper_scenario(duration=1.0).to_dict()))
    before = set(Path(tempfile.gettempdir()).glob("flowform-certs-*"))
    out, local = tmp_path / "secure.mcap", tmp_path / "local.mcap"
    assert main(["run", str(scenario), "--secure", "--out", str(out), "--run-id", "run-secure", "--quiet"]) == 1
    assert "error" not in capsys.readouterr().err  # a 1 s run ends by time-out: exit 1, no error
    assert set(Path(tempfile.gettempdir()).glob("flowform-certs-*")) == before
    run_in_process(paper_scenario(duration=1.0), local, "run-secure")
    assert filecmp.cmp(out, local, shallow=False)
    # given certificates that lack a participant, or a plain endpoint: one line, exit 2, nothing started
    issue(tmp_path / "certs", ["world", "logger", "leader", "follower-2"])
    assert main(["run", str(scenario), "--certs", str(tmp_path / "certs"), "--out", str(tmp_path / "b.mcap"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "follower-3.crt" in err and len(err.splitlines()) == 1 and not (tmp_path / "b.mcap").exists()
    plain = ["--listen", "tcp/127.0.0.1:7447"]
    assert main(["run", str(scenario), "--secure", *plain, "--out", str(tmp_path / "c.mcap")]) == 2
    assert "tls/HOST:PORT" in capsys.readouterr().err
