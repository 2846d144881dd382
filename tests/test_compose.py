"""compose.yaml: ``flowform up`` (its services as local processes), validation by the real
Compose v2 binary, and a real podman-compose run of the containers."""

from __future__ import annotations

import filecmp
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import yaml

from flowform.scenario import load_scenario
from flowform_cli.main import main
from flowform_cli.runner import run_in_process
from flowform_cli.up import interpolate
from flowform_protocol.recording import read_recording

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "compose.yaml"
SERVICES = {"world", "leader", "follower", "logger"}
FOLLOWERS = 3  # --scale follower=3: 4 robots


def short_scenario(folder: Path) -> Path:
    """The paper scenario cut to 2 s (201 ticks), in a folder of its own."""
    data = load_scenario(ROOT / "scenarios" / "paper.yaml").to_dict()
    data["duration"] = 2.0
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "short.json"  # JSON is YAML
    path.write_text(json.dumps(data))
    return path


def assert_equals_in_process(recording: Path, scenario: Path, run_id: str, tmp_path: Path) -> None:
    """Complete, 4 robots, and byte for byte the in-process recording of the same run."""
    rec = read_recording(recording)
    assert not rec.truncated, rec.truncation_reason
    assert rec.n_robots == FOLLOWERS + 1 and rec.run_id == run_id and rec.ticks == 201
    local = tmp_path / "in-process.mcap"
    run_in_process(load_scenario(scenario).with_overrides(followers=FOLLOWERS), local, run_id)
    assert read_recording(local).messages == rec.messages
    assert filecmp.cmp(recording, local, shallow=False)


# -- flowform up -----------------------------------------------------------------------------
def test_interpolation_follows_compose():
    env = {"SET": "a", "EMPTY": ""}
    assert interpolate("${SET:-x} ${EMPTY:-x} ${UNSET:-x} ${EMPTY-x} ${UNSET-x}", env) == "a x x  x"
    assert interpolate("$SET-$$HOME-${UNSET}-${SET:+on}${UNSET:+on}", env) == "a-$HOME--on"
    assert interpolate({"k": ["${UNSET:-${SET}}", 3]}, env) == {"k": ["a", 3]}
    with pytest.raises(Exception, match="UNSET is required: say so"):
        interpolate("${UNSET:?say so}", env, "services.world.command")


def test_up_translates_the_compose_services_for_local_processes(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FLOWFORM_RUN_ID", "dry")
    monkeypatch.delenv("FLOWFORM_SCENARIO", raising=False)
    code = main(["up", "-f", str(COMPOSE), "--scale", f"follower={FOLLOWERS}", "--out", str(tmp_path / "rec"),
                 "--dry-run"])
    assert code == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split(":", 1)[0] for line in lines]
    assert names == ["world", "leader", "follower_1", "follower_2", "follower_3", "logger"]
    cmds = {name: line.split(": ", 1)[1].split() for name, line in zip(names, lines, strict=True)}
    listen = next(a for a in cmds["world"] if a.startswith("FLOWFORM_LISTEN="))
    port = listen.rsplit(":", 1)[1]
    assert listen == f"FLOWFORM_LISTEN=tcp/127.0.0.1:{port}" and port != "7447"
    for name, cmd in cmds.items():
        assert cmd[cmd.index("-C") + 1] == str(ROOT)  # the image's /app is the build context
        assert f"FLOWFORM_CONNECT=tcp/127.0.0.1:{port}" in cmd and "FLOWFORM_RUN_ID=dry" in cmd
        assert sys.executable in cmd, name
    world = cmds["world"]
    assert world[world.index("--scenario") + 1] == "scenarios/paper.yaml"
    assert world[world.index("--followers") + 1] == str(FOLLOWERS)
    logger = cmds["logger"]
    assert logger[logger.index("--out") + 1] == str(tmp_path / "rec")


@pytest.mark.parametrize(("args", "message"), [
    (["-f", "no-such-compose.yaml"], "no-such-compose.yaml: no such compose file"),
    (["--scale", "robot=3"], "--scale: no such service 'robot'"),
    (["--scale", "follower:3"], "--scale: expected SERVICE=N"),
    (["--scale", "follower=-1"], "--scale: expected SERVICE=N"),
])
def test_up_rejects_bad_input_with_one_line_and_exit_2(args, message, capsys):
    argv = ["up", *(["-f", str(COMPOSE)] if "-f" not in args else []), *args, "--dry-run"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_up_merges_override_files_and_checks_the_follower_count(tmp_path, capsys):
    override = tmp_path / "override.yaml"
    override.write_text("services:\n  follower:\n    deploy: {replicas: 1}\n")
    assert main(["up", "-f", str(COMPOSE), "-f", str(override), "--dry-run"]) == 2
    assert "--followers 2 but 1 follower replica(s)" in capsys.readouterr().err


def test_up_checks_the_scenario_before_starting_anything(capsys, monkeypatch):
    monkeypatch.setenv("FLOWFORM_SCENARIO", "/no/such/scenario.yaml")
    assert main(["up", "-f", str(COMPOSE), "--quiet"]) == 2
    assert "/no/such/scenario.yaml" in capsys.readouterr().err


@pytest.mark.slow
def test_up_runs_the_compose_services_and_records_like_in_process(tmp_path, capsys, monkeypatch):
    scenario = short_scenario(tmp_path / "scenario")
    monkeypatch.setenv("FLOWFORM_SCENARIO", str(scenario))
    monkeypatch.setenv("FLOWFORM_RUN_ID", "up-test")
    out = tmp_path / "recordings"
    code = main(["up", "-f", str(COMPOSE), "--scale", f"follower={FOLLOWERS}", "--out", str(out)])
    captured = capsys.readouterr()
    assert "error" not in captured.err, captured.err
    assert code == 1  # a 2 s run ends in a time-out, as `flowform run` reports it
    assert "run up-test (paper, 4 robots): timeout" in captured.out
    assert_equals_in_process(out / "up-test.mcap", scenario, "up-test", tmp_path)


# -- Compose v2 validation -------------------------------------------------------------------
def compose_binary() -> Path:
    """The Compose v2 binary that compose-go ships (its Python wrapper always exits 0)."""
    spec = importlib.util.find_spec("compose")
    binary = Path(spec.origin).parent / "docker-compose" if spec and spec.origin else None
    if binary is None or not binary.is_file():
        if os.environ.get("CI"):
            pytest.fail("compose-go is not installed: CI must run .ci/containers.sh before pytest")
        pytest.skip("compose-go is not installed (bash .ci/containers.sh)")
    return binary


def compose_config(files: list[Path], *args: str, **env: str) -> subprocess.CompletedProcess:
    cmd = [str(compose_binary()), *(a for f in files for a in ("-f", str(f))), "config", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env={**os.environ, **env})


def test_compose_v2_accepts_compose_yaml():
    listed = compose_config([COMPOSE], "--services")
    assert listed.returncode == 0, listed.stderr
    assert set(listed.stdout.split()) == SERVICES
    config = compose_config([COMPOSE], "--format", "json", FLOWFORM_FOLLOWERS="3", FLOWFORM_RUN_ID="v")
    assert config.returncode == 0, config.stderr
    services = json.loads(config.stdout)["services"]
    assert services["follower"]["deploy"]["replicas"] == 3
    assert services["world"]["command"][-2:] == ["--followers", "3"]
    assert {s["image"] for s in services.values()} == {"flowform:latest"}
    assert services["logger"]["volumes"][0]["target"] == "/recordings"
    assert all(s["environment"]["FLOWFORM_RUN_ID"] == "v" for s in services.values())
    assert all(set(s["ulimits"]) == {"nofile", "nproc"} for s in services.values())


@pytest.mark.parametrize(("change", "message"), [
    (lambda doc: doc["services"]["world"].update(restart_policy="always"), "restart_policy"),
    (lambda doc: doc["services"]["follower"]["deploy"].update(replicas="many"), "replicas"),
    (lambda doc: doc["services"]["leader"].update(command={"python": "-m"}), "command"),
])
def test_compose_v2_rejects_an_invalid_variant(tmp_path, change, message):
    doc = yaml.safe_load(COMPOSE.read_text())
    change(doc)
    bad = tmp_path / "compose.yaml"
    bad.write_text(yaml.safe_dump(doc))
    result = compose_config([bad], "--quiet")
    assert result.returncode != 0
    assert message in result.stderr, result.stderr


# -- podman-compose ------------------------------------------------------------------------
def require_podman() -> None:
    if shutil.which("podman") is None:
        if os.environ.get("CI"):
            pytest.fail("podman is not installed: CI must run .ci/containers.sh before pytest")
        pytest.skip("podman is not installed on this machine (as root: bash .ci/containers.sh)")
    if os.geteuid() != 0 and not os.environ.get("CI"):
        pytest.skip("the compose run uses rootful podman (set up by .ci/containers.sh as root)")


def mounts_override(path: Path, scenario: Path, recordings: Path) -> Path:
    """Only the short scenario and a recordings folder: the services keep the compose file's
    own network (the project's bridge network, the world reached by its service name), so the
    run needs everything podman's default network needs (netavark, iptables, aardvark-dns)."""
    services = {"world": {"volumes": [f"{scenario.parent}:/scenario:ro"]},
                "logger": {"volumes": [f"{recordings}:/recordings"]}}
    path.write_text(yaml.safe_dump({"services": services}))
    return path


def prepare_containers(tmp_path: Path) -> tuple[Path, Path, Path]:
    """Podman and the images ready (.ci/containers.sh), a short scenario, a recordings folder
    and the compose override that mounts them: (scenario, recordings, override)."""
    require_podman()
    venv = Path(sys.executable).parent.parent  # podman-compose and compose-go go into this venv
    setup = subprocess.run(["bash", str(ROOT / ".ci" / "containers.sh")], capture_output=True, text=True,
                           timeout=1200, env={**os.environ, "FLOWFORM_VENV": str(venv)})
    assert setup.returncode == 0, setup.stdout + setup.stderr
    print(setup.stdout)
    scenario = short_scenario(tmp_path / "scenario")
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    return scenario, recordings, mounts_override(tmp_path / "override.yaml", scenario, recordings)


def project_containers(project: str, fmt: str) -> list[str]:
    label = f"label=io.podman.compose.project={project}"
    cmd = ["podman", "ps", "-a", "--filter", label, "--format", fmt]
    return subprocess.run(cmd, capture_output=True, text=True).stdout.splitlines()


def remove_project(project: str) -> None:
    """Every container of the project (with their dependents: podman refuses them one by one)."""
    for _ in range(3):
        ids = project_containers(project, "{{.ID}}")
        if not ids:
            return
        subprocess.run(["podman", "rm", "-f", "--depend", *ids], capture_output=True)


@pytest.mark.slow
def test_podman_compose_runs_the_containers_and_records_like_in_process(tmp_path):
    scenario, recordings, override = prepare_containers(tmp_path)
    project = f"flowform-test-{uuid.uuid4().hex[:8]}"
    podman_compose = Path(sys.executable).parent / "podman-compose"
    base = [str(podman_compose), "-p", project, "-f", str(COMPOSE), "-f", str(override)]
    env = {**os.environ, "FLOWFORM_SCENARIO": f"/scenario/{scenario.name}", "FLOWFORM_RUN_ID": "podman-test",
           "FLOWFORM_FOLLOWERS": str(FOLLOWERS)}
    try:
        run = subprocess.run([*base, "up", "--abort-on-container-failure"], capture_output=True, text=True,
                             timeout=300, env=env)
        exits = project_containers(project, "{{.Names}} {{.ExitCode}}")
        networks = set(project_containers(project, "{{.Networks}}"))
    finally:
        subprocess.run([*base, "down"], capture_output=True, timeout=120, env=env)
        remove_project(project)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    codes = dict(line.rsplit(" ", 1) for line in exits)
    assert len(codes) == 3 + FOLLOWERS and set(codes.values()) == {"0"}, exits
    assert networks == {f"{project}_default"}, networks  # the compose file's own network, not the host's
    assert '"done": "timeout", "ticks": 201' in run.stdout
    assert_equals_in_process(recordings / "podman-test.mcap", scenario, "podman-test", tmp_path)


def test_up_with_grouped_replicas_keeps_the_worlds_follower_count(capsys, monkeypatch):
    """FLOWFORM_GROUP_SIZE=25: 4 replicas host the 99 followers of FLOWFORM_FOLLOWERS=99, so
    --scale sets only the replica count; 3 replicas (75 followers) are refused."""
    monkeypatch.setenv("FLOWFORM_FOLLOWERS", "99")
    monkeypatch.setenv("FLOWFORM_GROUP_SIZE", "25")
    monkeypatch.delenv("FLOWFORM_SCENARIO", raising=False)
    assert main(["up", "-f", str(COMPOSE), "--scale", "follower=4", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    cmds = {line.split(":", 1)[0]: line.split(": ", 1)[1].split() for line in lines}
    world = cmds["world"]
    assert world[world.index("--followers") + 1] == "99"
    followers = [cmd for name, cmd in cmds.items() if name.startswith("follower_")]
    assert len(followers) == 4 and all("FLOWFORM_GROUP_SIZE=25" in cmd for cmd in followers)
    assert main(["up", "-f", str(COMPOSE), "--scale", "follower=3", "--dry-run"]) == 2
    assert "would host 75" in capsys.readouterr().err
