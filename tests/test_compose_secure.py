"""compose.secure.yaml: the compose services with TLS, mutual authentication and access
control; each service mounts the CA's certificate and its own certificate and key only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from test_compose import (
    COMPOSE,
    FOLLOWERS,
    ROOT,
    assert_equals_in_process,
    compose_config,
    prepare_containers,
    project_containers,
    remove_project,
    short_scenario,
)

from flowform_cli.main import main
from flowform_services.security import issue

SECURE = ROOT / "compose.secure.yaml"
CERT_OF = {"world": "world", "leader": "leader", "follower": "follower", "logger": "logger"}


def test_compose_v2_merges_the_secure_override(tmp_path):
    config = compose_config([COMPOSE, SECURE], "--format", "json", FLOWFORM_CERTS_DIR=str(tmp_path))
    assert config.returncode == 0, config.stderr
    services = json.loads(config.stdout)["services"]
    for name, service in services.items():
        env = service["environment"]
        assert env["FLOWFORM_CERTS"] == "/certs"
        assert env.get("FLOWFORM_LISTEN" if name == "world" else "FLOWFORM_CONNECT", "").startswith("tls/"), name
        mounted = {v["target"]: v["source"] for v in service["volumes"] if v["target"].startswith("/certs/")}
        own = {"/certs/ca.crt", f"/certs/{CERT_OF[name]}.crt", f"/certs/{CERT_OF[name]}.key"}
        assert set(mounted) == own | ({"/certs/participants.txt"} if name == "world" else set()), name
        assert all(source.startswith(str(tmp_path)) for source in mounted.values())
    assert "/recordings" in {v["target"] for v in services["logger"]["volumes"]}  # merged, not replaced


def test_up_dry_run_points_every_service_at_its_certificates(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FLOWFORM_CERTS_DIR", str(tmp_path / "certs"))
    monkeypatch.delenv("FLOWFORM_SCENARIO", raising=False)
    assert main(["up", "-f", str(COMPOSE), "-f", str(SECURE), "--out", str(tmp_path / "rec"), "--dry-run"]) == 0
    for line in capsys.readouterr().out.splitlines():
        cmd = line.split(": ", 1)[1].split()
        assert f"FLOWFORM_CERTS={tmp_path / 'certs'}" in cmd, line
        assert any(a.startswith(("FLOWFORM_CONNECT=tls/127.0.0.1:", "FLOWFORM_LISTEN=tls/127.0.0.1:")) for a in cmd)


@pytest.mark.slow
def test_up_with_the_secure_override_records_like_in_process(tmp_path, capsys, monkeypatch):
    issue(tmp_path / "certs", ["world", "logger", "leader", "follower"])
    scenario = short_scenario(tmp_path / "scenario")
    monkeypatch.setenv("FLOWFORM_CERTS_DIR", str(tmp_path / "certs"))
    monkeypatch.setenv("FLOWFORM_SCENARIO", str(scenario))
    monkeypatch.setenv("FLOWFORM_RUN_ID", "up-secure")
    out = tmp_path / "recordings"
    code = main(["up", "-f", str(COMPOSE), "-f", str(SECURE), "--scale", f"follower={FOLLOWERS}", "--out", str(out)])
    captured = capsys.readouterr()
    assert "error" not in captured.err, captured.err
    assert code == 1  # a 2 s run ends in a time-out
    assert_equals_in_process(out / "up-secure.mcap", scenario, "up-secure", tmp_path)


@pytest.mark.slow
def test_podman_compose_with_tls_records_like_in_process(tmp_path):
    scenario, recordings, override = prepare_containers(tmp_path)
    issue(tmp_path / "certs", ["world", "logger", "leader", "follower"])
    project = f"flowform-tls-{uuid.uuid4().hex[:8]}"
    podman_compose = Path(sys.executable).parent / "podman-compose"
    base = [str(podman_compose), "-p", project, "-f", str(COMPOSE), "-f", str(SECURE), "-f", str(override)]
    env = {**os.environ, "FLOWFORM_SCENARIO": f"/scenario/{scenario.name}", "FLOWFORM_RUN_ID": "podman-tls",
           "FLOWFORM_FOLLOWERS": str(FOLLOWERS), "FLOWFORM_CERTS_DIR": str(tmp_path / "certs")}
    try:
        run = subprocess.run([*base, "up", "--abort-on-container-failure"], capture_output=True, text=True,
                             timeout=300, env=env)
        exits = project_containers(project, "{{.Names}} {{.ExitCode}}")
    finally:
        subprocess.run([*base, "down"], capture_output=True, timeout=120, env=env)
        remove_project(project)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    codes = dict(line.rsplit(" ", 1) for line in exits)
    assert len(codes) == 3 + FOLLOWERS and set(codes.values()) == {"0"}, exits
    assert_equals_in_process(recordings / "podman-tls.mcap", scenario, "podman-tls", tmp_path)
