"""``flowform up``: the services of a compose file as local processes, no container engine.

Reads the compose file(s) the way Compose does, as far as this project needs: ``${VAR}``,
``${VAR:-default}`` (and ``-``, ``?``, ``:?``, ``+``, ``:+``, ``$$``) from the environment and
the project's ``.env``; later ``-f`` files merged over earlier ones; replicas from
``deploy.replicas`` or ``scale``.  Each service's own ``entrypoint``/``command`` and
``environment`` are then translated for the local machine:

- Zenoh endpoints naming a service, ``0.0.0.0`` or ``localhost`` -> ``127.0.0.1``, each port
  replaced by a free one (the same everywhere, so the world and its clients still agree);
- container paths under a bind mount -> the host folder (``/recordings`` -> ``./out``), the
  image's working directory (its Containerfile's ``WORKDIR``) -> the build context;
- the image's ``python`` -> this interpreter (``sys.executable``).

``--scale SERVICE=N`` sets the replica count and, when ``deploy.replicas`` is a ``${VAR}``
(FLOWFORM_FOLLOWERS in compose.yaml), that variable too, so the world's ``--followers`` agrees.
The processes run under :func:`flowform_cli.cosim.run_cosim`, world first; each gets its own
environment and working directory through ``env -C DIR K=V ... CMD``.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from flowform import limits, safe_yaml
from flowform_cli.errors import EXIT_FAILED, EXIT_OK, UsageError
from flowform_services.args import seconds

DEFAULT_FILES = ("compose.yaml", "compose.yml", "docker-compose.yaml", "docker-compose.yml")
WORLD = "world"
LOCAL_HOSTS = {"0.0.0.0", "localhost", "127.0.0.1", "[::]", "[::1]"}

_VAR = re.compile(r"\$(?:(?P<escaped>\$)|\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)"
                  r"(?:(?P<op>:?[-?+])(?P<arg>(?:[^{}]|\{[^{}]*\})*))?\}|(?P<named>[A-Za-z_][A-Za-z0-9_]*))")
_ENDPOINT = re.compile(r"\b(?P<proto>tcp|udp|tls|quic|ws)/(?P<host>\[[^\]]*\]|[^,:/\s\[\]]+):(?P<port>\d+)")
_PYTHON = re.compile(r"python(\d+(\.\d+)?)?")


# -- reading the compose files -------------------------------------------------------------
def interpolate(value: Any, env: dict[str, str], where: str = "") -> Any:
    """Compose's variable substitution on every string of ``value`` (keys are left alone)."""
    if isinstance(value, dict):
        return {k: interpolate(v, env, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env, f"{where}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m["escaped"]:
            return "$"
        name = m["braced"] or m["named"]
        op, arg = m["op"], m["arg"] or ""
        present = name in env
        nonempty = present and env[name] != ""
        if op in (":-", "-"):
            return env[name] if (nonempty if op == ":-" else present) else interpolate(arg, env, where)
        if op in (":?", "?"):
            if not (nonempty if op == ":?" else present):
                raise UsageError(f"{where}: variable {name} is required: {arg or 'not set'}")
            return env[name]
        if op in (":+", "+"):
            return interpolate(arg, env, where) if (nonempty if op == ":+" else present) else ""
        return env.get(name, "")

    return _VAR.sub(sub, value)


def _normalise_service(service: dict) -> dict:
    """Mappings for the keys that Compose merges by key: environment, volumes (by target)."""
    service = dict(service)
    env = service.get("environment")
    if isinstance(env, list):
        service["environment"] = dict(item.split("=", 1) if "=" in item else (item, None) for item in env)
    if isinstance(service.get("volumes"), list):
        service["volumes"] = {_mount_target(v): v for v in service["volumes"]}
    return service


def _mount_target(volume: Any) -> str:
    if isinstance(volume, dict):
        return str(volume.get("target", ""))
    parts = str(volume).split(":")
    return parts[1] if len(parts) > 1 else parts[0]


def _merge(base: Any, over: Any) -> Any:
    if isinstance(base, dict) and isinstance(over, dict):
        merged = dict(base)
        for key, value in over.items():
            merged[key] = _merge(base[key], value) if key in base else value
        return merged
    return over  # lists (command, entrypoint, ...) and scalars are replaced


def load_compose(files: list[Path]) -> dict:
    """The merged, not yet interpolated document of ``files``."""
    merged: dict = {}
    for path in files:
        try:
            doc = safe_yaml.load(safe_yaml.read_text(path))  # bounded; duplicate keys refused
        except FileNotFoundError:
            raise UsageError(f"{path}: no such compose file") from None
        except OSError as exc:
            raise UsageError(f"{path}: cannot read: {exc.strerror or exc}") from None
        except safe_yaml.InputError as exc:
            raise UsageError(f"{path}: {exc}") from None
        except yaml.YAMLError as exc:
            raise UsageError(f"{path}: not valid YAML: {' '.join(str(exc).split())[:300]}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
            raise UsageError(f"{path}: not a compose file (no 'services' mapping)")
        for name, service in doc["services"].items():
            if not isinstance(service, dict):
                raise UsageError(f"{path}: services.{name}: must be a mapping")
            doc["services"][name] = _normalise_service(service)
        merged = _merge(merged, doc)
    return merged


def read_dotenv(path: Path) -> dict[str, str]:
    env: dict[str, str] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            line = line.strip()
            if line and not line.startswith("#") and "=" in line:
                key, value = line.removeprefix("export ").split("=", 1)
                env[key.strip()] = value.strip().strip("'\"")
    return env


def parse_scale(items: list[str], services: dict) -> dict[str, int]:
    scale: dict[str, int] = {}
    for item in items:
        name, sep, count = item.partition("=")
        if not sep or not name or not count.isascii() or not count.isdigit():
            raise UsageError(f"--scale: expected SERVICE=N (N >= 0), got '{item[:60]}'")
        if int(count) > limits.MAX_SCALE:
            raise UsageError(f"--scale: at most {limits.MAX_SCALE} replicas, got {count[:40]}")
        if name not in services:
            raise UsageError(f"--scale: no such service '{name}' (services: {', '.join(services)})")
        if name == WORLD and int(count) != 1:
            raise UsageError("--scale: the world (router and clock) runs exactly once")
        scale[name] = int(count)
    return scale


# -- translating one service ---------------------------------------------------------------
@dataclass
class LocalService:
    """One service, translated: argv and environment as the local processes get them."""

    name: str
    replicas: int
    argv: list[str]
    env: dict[str, str]
    cwd: Path
    mounts: list[tuple[str, Path]] = field(default_factory=list)  # (container path, host path)


def _as_argv(value: Any, where: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return shlex.split(value)
    if isinstance(value, list):
        return [str(v) for v in value]
    raise UsageError(f"{where}: must be a list or a string")


def _image_workdir(build: Any, project: Path) -> tuple[str, Path] | None:
    """(WORKDIR of the image's Containerfile, its build context on the host)."""
    if build is None:
        return None
    build = {"context": build} if isinstance(build, str) else build
    context = (project / str(build.get("context", "."))).resolve()
    names = [build["dockerfile"]] if build.get("dockerfile") else ["Containerfile", "Dockerfile"]
    for name in names:
        path = context / name
        if path.is_file():
            workdirs = re.findall(r"(?im)^\s*WORKDIR\s+(\S+)\s*$", path.read_text())
            return (workdirs[-1].rstrip("/") or "/", context) if workdirs else None
    return None


class Translator:
    """Endpoints, container paths and the interpreter, as the local machine needs them."""

    def __init__(self, service_names: set[str]) -> None:
        self.hosts = service_names | LOCAL_HOSTS
        self.ports: dict[str, int] = {}

    def endpoint(self, text: str) -> str:
        from flowform_cli.cosim import free_port

        def sub(m: re.Match) -> str:
            if m["host"] not in self.hosts:
                return m[0]  # a real remote endpoint: leave it
            if m["port"] not in self.ports:
                while (port := free_port()) in self.ports.values():
                    pass
                self.ports[m["port"]] = port
            return f"{m['proto']}/127.0.0.1:{self.ports[m['port']]}"

        return _ENDPOINT.sub(sub, text)

    @staticmethod
    def path(text: str, mounts: list[tuple[str, Path]]) -> str:
        key, sep, value = text.partition("=") if text.startswith("--") else ("", "", text)
        if not value.startswith("/"):
            return text
        for target, host in sorted(mounts, key=lambda m: -len(m[0])):
            if value == target or value.startswith(target.rstrip("/") + "/"):
                value = str(host) + value[len(target.rstrip("/")):]
                break
        else:  # a folder of single files mounted from one host folder (compose.secure.yaml's certificates)
            parents = {host.parent for target, host in mounts if target.rpartition("/")[0] == value.rstrip("/")}
            if len(parents) == 1:
                value = str(parents.pop())
        return f"{key}{sep}{value}"

    def value(self, text: str, mounts: list[tuple[str, Path]]) -> str:
        return self.path(self.endpoint(text), mounts)


def _mounts(service: dict, project: Path, volumes_dir: Path, where: str) -> list[tuple[str, Path]]:
    mounts = []
    for volume in (service.get("volumes") or {}).values():
        if isinstance(volume, dict):
            kind, target = volume.get("type", "volume"), volume.get("target")
            source = str(volume.get("source", ""))
        else:
            parts = str(volume).split(":")
            source, target = (parts[0], parts[1]) if len(parts) > 1 else ("", parts[0])
            kind = "bind" if source.startswith((".", "/", "~")) else "volume"
        if not target:
            raise UsageError(f"{where}.volumes: a mount without a target: {volume}")
        if kind == "bind":
            host = (project / Path(source).expanduser()).resolve()
            if not host.exists():  # as Compose does: a missing bind source becomes a folder
                host.mkdir(parents=True)
        else:  # named or anonymous volume: a folder of this run
            host = volumes_dir / (source or target.strip("/").replace("/", "_"))
            host.mkdir(parents=True, exist_ok=True)
        mounts.append((str(target).rstrip("/") or "/", host))
    return mounts


def translate(doc: dict, project: Path, scale: dict[str, int], volumes_dir: Path,
              out: Path | None = None) -> list[LocalService]:
    services: dict[str, dict] = doc["services"]
    translator = Translator(set(services))
    builds = {s.get("image"): s.get("build") for s in services.values() if s.get("build") is not None}
    result = []
    for name in _start_order(services):
        service, where = services[name], f"services.{name}"
        replicas = scale.get(name, service.get("scale", (service.get("deploy") or {}).get("replicas", 1)))
        try:
            replicas = int(replicas)
        except (TypeError, ValueError):
            raise UsageError(f"{where}: replicas must be a whole number, got '{replicas}'") from None
        argv = _as_argv(service.get("entrypoint"), f"{where}.entrypoint") + _as_argv(
            service.get("command"), f"{where}.command")
        if not argv:
            raise UsageError(f"{where}: no command (a local run needs the service's own command)")
        mounts = _mounts(service, project, volumes_dir, where)
        if out is not None and "flowform_services.logger" in argv:
            mounts = _redirect_recordings(argv, service, mounts, out)
        image_dir = _image_workdir(service.get("build", builds.get(service.get("image"))), project)
        path_map = [*mounts, *([image_dir] if image_dir else [])]
        env = {str(k): translator.value(str(v), path_map)
               for k, v in (service.get("environment") or {}).items() if v is not None}
        argv = [translator.value(a, path_map) for a in argv]
        if _PYTHON.fullmatch(Path(argv[0]).name):
            argv[0] = sys.executable
        default_dir = image_dir[1] if image_dir else project
        workdir = service.get("working_dir")
        cwd = Path(translator.path(str(workdir), path_map)) if workdir else default_dir
        result.append(LocalService(name, replicas, argv, env, cwd.resolve(), mounts))
    return result


def _start_order(services: dict[str, dict]) -> list[str]:
    """The world first, then by depends_on, else in file order."""
    order: list[str] = []

    def visit(name: str, path: tuple[str, ...]) -> None:
        if name in order:
            return
        if name in path:
            raise UsageError(f"services.{name}.depends_on: a cycle: {' -> '.join((*path, name))}")
        deps = services[name].get("depends_on") or []
        for dep in deps:
            if dep not in services:
                raise UsageError(f"services.{name}.depends_on: no such service '{dep}'")
            visit(dep, (*path, name))
        order.append(name)

    if WORLD in services:
        visit(WORLD, ())
    for name in services:
        visit(name, ())
    return order


def _redirect_recordings(argv: list[str], service: dict, mounts: list[tuple[str, Path]],
                         out: Path) -> list[tuple[str, Path]]:
    """--out DIR: the logger's recordings go to DIR (its mount's host side, or --out itself)."""
    out.mkdir(parents=True, exist_ok=True)  # a folder, so the logger writes DIR/<run_id>.mcap
    target = _option(argv, "--out") or (service.get("environment") or {}).get("FLOWFORM_OUT")
    for i, (container, _host) in enumerate(mounts):
        if target and (target == container or target.startswith(container.rstrip("/") + "/")):
            return [*mounts[:i], (container, out.resolve()), *mounts[i + 1:]]
    argv[:] = [a for a in _without_option(argv, "--out")] + ["--out", str(out.resolve())]
    return mounts


def _option(argv: list[str], flag: str) -> str | None:
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def _without_option(argv: list[str], flag: str) -> Iterator[str]:
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == flag:
            skip = True
        elif not arg.startswith(flag + "="):
            yield arg


# -- running -------------------------------------------------------------------------------
@dataclass
class LaunchPlan:
    services: list[LocalService]
    commands: dict[str, list[str]]
    recording: Path | None
    scenario: Path | None


def find_compose_files(files: list[Path] | None) -> list[Path]:
    if files:
        for path in files:
            if not path.is_file():
                raise UsageError(f"{path}: no such compose file")
        return files
    for name in DEFAULT_FILES:
        if Path(name).is_file():
            return [Path(name)]
    raise UsageError(f"no compose file here (looked for {', '.join(DEFAULT_FILES)}); name one with -f")


@contextmanager
def _shape_errors(files: list[Path]) -> Iterator[None]:
    """A compose file is arbitrary YAML: a value of the wrong type anywhere is bad input."""
    try:
        yield
    except (AttributeError, TypeError, KeyError, ValueError, IndexError) as exc:
        name = ", ".join(str(f) for f in files)
        raise UsageError(f"{name}: not a compose file that flowform up understands "
                         f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") from None


@contextmanager
def launch_plan(files: list[Path] | None, scale_items: list[str], out: Path | None = None,
                progress: bool = True) -> Iterator[LaunchPlan]:
    """Read, interpolate and translate; yields the commands (named volumes live meanwhile)."""
    files = find_compose_files(files)
    project = files[0].resolve().parent
    with _shape_errors(files):
        raw = load_compose(files)
        scale = parse_scale(scale_items, raw["services"])
        env = {**read_dotenv(project / ".env"), **os.environ}
        for name, count in scale.items():  # deploy.replicas: ${VAR...} -> VAR=N, so its users agree
            replicas = (raw["services"][name].get("deploy") or {}).get("replicas")
            m = _VAR.fullmatch(replicas.strip()) if isinstance(replicas, str) else None
            grouped = (env.get("FLOWFORM_GROUP_SIZE") or "1") != "1"  # replicas host ranges: the count is not theirs
            if m and (m["braced"] or m["named"]) and not grouped:
                env[m["braced"] or m["named"]] = str(count)
        doc = interpolate(raw, env)
        if WORLD not in doc["services"]:
            raise UsageError(f"{files[0]}: no service '{WORLD}' (the router and clock of the run)")
    shell_env = shutil.which("env")
    if shell_env is None:
        raise UsageError("the 'env' program is not on PATH (needed to give each process its environment)")
    with tempfile.TemporaryDirectory(prefix="flowform-up-") as volumes:
        with _shape_errors(files):
            services = translate(doc, project, scale, Path(volumes), out)
            _check_followers(services)
            commands: dict[str, list[str]] = {}
            recording = scenario = None
            for svc in services:
                argv = list(svc.argv)
                if "flowform_services.world" in argv:
                    scenario = _resolve(_option(argv, "--scenario"), svc.cwd)
                    if progress and "--progress" not in argv:
                        argv.append("--progress")
                    if "--supervised" not in argv:  # the launcher names killed or stopped processes to it
                        argv.append("--supervised")
                if "flowform_services.logger" in argv:
                    recording = _recording_path(svc)
                assignments = [f"{key}={value}" for key, value in svc.env.items()]
                for k in range(1, svc.replicas + 1):
                    name = svc.name if svc.replicas == 1 else f"{svc.name}_{k}"
                    commands[name] = [shell_env, "-C", str(svc.cwd), *assignments, *argv]
        yield LaunchPlan(services, commands, recording, scenario)


def _resolve(path: str | None, cwd: Path) -> Path | None:
    return None if path is None else (cwd / path)


def _recording_path(svc: LocalService) -> Path:
    """Where the logger writes: its --out (or FLOWFORM_OUT), a folder meaning <run_id>.mcap."""
    out = _option(svc.argv, "--out") or svc.env.get("FLOWFORM_OUT") or os.environ.get("FLOWFORM_OUT") \
        or "out/run.mcap"
    run_id = _option(svc.argv, "--run-id") or svc.env.get("FLOWFORM_RUN_ID") \
        or os.environ.get("FLOWFORM_RUN_ID") or "default"
    path = svc.cwd / out
    return path / f"{run_id}.mcap" if path.is_dir() else path


def _check_followers(services: list[LocalService]) -> None:
    """The world's --followers must match the follower replicas, or it waits for ghosts."""
    world = next((s for s in services if "flowform_services.world" in s.argv), None)
    followers = [s for s in services if "flowform_services.follower" in s.argv and _option(s.argv, "--index") is None
                 and "FLOWFORM_INDEX" not in s.env]
    wanted = _option(world.argv, "--followers") if world else None
    if wanted is None or not followers or not wanted.isdigit():
        return
    # a replica with FLOWFORM_GROUP_SIZE (or --group-size) K claims up to K followers
    sizes = [int(_option(s.argv, "--group-size") or s.env.get("FLOWFORM_GROUP_SIZE") or 1) for s in followers]
    replicas = sum(s.replicas for s in followers)
    hosted = sum(s.replicas * k for s, k in zip(followers, sizes, strict=True))
    if max(sizes) == 1 and int(wanted) != replicas:
        raise UsageError(f"the world runs with --followers {wanted} but {replicas} follower replica(s) would "
                     f"run (use --scale {followers[0].name}={wanted})")
    if max(sizes) > 1 and not hosted - max(sizes) < int(wanted) <= hosted:
        raise UsageError(f"the world runs with --followers {wanted} but {replicas} follower replica(s) of up to "
                         f"{max(sizes)} followers each would host {hosted} (too few, or a replica with none)")


def run_up(files: list[Path] | None, scale_items: list[str], out: Path | None = None,
           quiet: bool = False, as_json: bool = False, dry_run: bool = False, force: bool = False) -> int:
    """``flowform up``: exit 0 when the leader arrived, 1 when the run failed, 2 on bad input."""
    from flowform.scenario import load_scenario
    from flowform_cli.cosim import run_cosim
    from flowform_cli.progress import Progress
    from flowform_cli.report import print_report

    with launch_plan(files, scale_items, out, progress=not quiet) as p:
        if p.recording is not None and not dry_run:  # a recording is never lost
            if p.recording.exists() and not force:
                raise UsageError(f"{p.recording} exists: give --force to overwrite it, or set FLOWFORM_RUN_ID "
                                 "for another file")
            for name, cmd in p.commands.items():
                if "flowform_services.logger" in cmd:
                    p.commands[name] = [*cmd, "--force"]
        if dry_run:
            for name, cmd in p.commands.items():
                print(f"{name}: {shlex.join(cmd)}")
            return EXIT_OK
        scenario = load_scenario(p.scenario) if p.scenario is not None else None
        if not quiet:
            counts = ", ".join(s.name if s.replicas == 1 else f"{s.name} x{s.replicas}" for s in p.services)
            print(f"flowform up: {counts} as local processes", file=sys.stderr)
        bar = Progress(scenario.tc, scenario.max_ticks, enabled=not quiet) if scenario else None
        try:  # the services refuse a bad value themselves, in one line
            stall = seconds(os.environ.get("FLOWFORM_TICK_TIMEOUT", "10"))
        except (ValueError, argparse.ArgumentTypeError):
            stall = 10.0
        cosim = run_cosim(p.commands, progress=bar.update if bar else None, stall=stall)
        if bar:
            bar.close()
        if not cosim.ok:
            for line in cosim.errors[:1]:
                print(f"flowform up: error: {line}", file=sys.stderr)
            if not quiet and p.recording is not None and p.recording.exists():
                print(f"flowform up: the recording so far is in {p.recording}", file=sys.stderr)
            return EXIT_FAILED
        if not quiet and p.recording is not None:
            print_report(p.recording, as_json=as_json)
        return EXIT_OK if cosim.summary.get("done") == "arrived" else EXIT_FAILED
