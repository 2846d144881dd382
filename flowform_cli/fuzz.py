"""Seeded fuzzing of every input path of the ``flowform`` command (a development tool).

Three families of bad input, each made from the project's own files by a seeded generator:

- scenario files: the shipped scenarios with mutated numbers (huge, tiny, non-finite, wrong
  types), mutated structure (values swapped, keys dropped or duplicated, obstacles repeated),
  flipped or invalid bytes, deep nesting and alias bombs; fed to ``panels`` and a short
  ``run --bus none``;
- recordings: the golden recordings truncated, with bytes flipped or ranges zeroed, and
  crafted ones (garbage or hostile metadata, messages that are not JSON or nest deeply, no
  ticks); fed to ``info``, ``report``, ``replay --check``, ``plot`` and ``view --save``;
- flags: random combinations of valid and invalid values for every subcommand, and bad
  compose files for ``up``.

Every case runs the real entry point, :func:`flowform_cli.main.main`, in this process (a few
through a real subprocess) and is classified: a traceback (an exception escaped ``main``),
a hang (over the time limit), an error of more than one line, a warning printed, a changed
recording accepted with exit 0, or fine.  The test suite runs a few hundred cases
(tests/test_fuzz.py); the full volumes run with::

    .venv/bin/python -m flowform_cli.fuzz --scenarios 5000 --recordings 1000 --flags 300
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))
RECORDINGS = sorted((ROOT / "recordings").glob("*.mcap"))
COMPOSE = ROOT / "compose.yaml"

#: Replacement tokens for numbers in scenario text: extremes, non-finite, wrong types.
NUMBERS = ["1e308", "-1e308", "1e309", "99999999999999999999999", "-99999999999999999999999", "1e-300",
           "0", "-1", "-0.0", ".nan", ".inf", "-.inf", "4000", "1e-12", "1e12", "0.5", "3", "2.5",
           "pi/0", "1e400pi", "x", "''", "[]", "{}", "null", "true", "[1, 2]", "1_000", "0x7fffffff",
           "2001-01-01", "!!binary aGVsbG8=", "'\u00e9\\n'", "7pi/4", "1e6", "123456789"]
#: Flag values: valid, out of range, non-finite, not numbers.
FLAG_NUMBERS = ["99999999999999999999", "-1", "nan", "inf", "-inf", "0", "1e400", "abc", "", "3", "0.5", "-0",
                "1e-9", "1", "2", "0x10", "1e3", " 5", "\u00e9"]


@dataclass
class Outcome:
    """How one command ended."""

    argv: list[str]
    code: int | None = None
    stderr: str = ""
    traceback: str = ""
    hung: bool = False
    warned: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def error_lines(self) -> int:
        return len([line for line in self.stderr.splitlines() if line.strip()])

    def verdict(self, bad_input: bool = True) -> str:
        """'traceback', 'hang', 'internal', 'multi-line', 'warning', 'wrong-code' (bad input that did not
        exit 2, where we know it is bad) or 'ok'."""
        if self.traceback:
            return "traceback"
        if ": internal error: " in self.stderr:  # the command's last-resort handler: a bug
            return "internal"
        if self.hung:
            return "hang"
        if self.code not in (0, None) and self.error_lines > 1:
            return "multi-line"
        if self.warned:
            return "warning"
        return "ok"


class _Hang(BaseException):
    """Raised by the interval timer: the case ran past its time limit (not an Exception, so
    the command's own handlers cannot swallow it)."""


def run_in_process(argv: list[str], timeout: float = 60.0) -> Outcome:
    """Run ``flowform ARGV`` through its real entry point in this process.  A hang is
    ``timeout`` seconds of this process's CPU time (ITIMER_PROF: a machine shared with other
    work does not make a slow case a hang), or ten times that of wall time."""
    from flowform_cli.main import main

    out = Outcome(list(argv))
    stderr, stdout = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM, signal.SIGPROF)}

    def alarm(*_: object) -> None:
        raise _Hang

    signal.signal(signal.SIGALRM, alarm)
    signal.signal(signal.SIGPROF, alarm)
    signal.setitimer(signal.ITIMER_PROF, timeout)
    signal.setitimer(signal.ITIMER_REAL, 10 * timeout)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stderr(stderr), \
                contextlib.redirect_stdout(stdout):
            warnings.simplefilter("always")
            try:
                out.code = main(argv)
            except SystemExit as exc:
                out.code = exc.code if isinstance(exc.code, int) else 1
            except _Hang:
                out.hung = True
            except BaseException as exc:
                out.traceback = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                if isinstance(exc, KeyboardInterrupt):
                    raise
        out.warned = [f"{w.category.__name__}: {w.message}" for w in caught]
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.setitimer(signal.ITIMER_PROF, 0)
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    out.seconds = time.perf_counter() - start
    out.stderr = stderr.getvalue()
    return out


def run_subprocess(argv: list[str], timeout: float = 60.0) -> Outcome:
    """Run ``flowform ARGV`` as a real process (python -m flowform_cli.main)."""
    out = Outcome(list(argv))
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "flowform_cli.main", *argv], capture_output=True,
                              timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        out.hung = True
        return out
    out.seconds = time.perf_counter() - start
    out.code = proc.returncode
    out.stderr = proc.stderr.decode("utf-8", "replace")
    if "Traceback (most recent call last)" in out.stderr:
        out.traceback = out.stderr.strip().splitlines()[-1]
    warned = [line for line in out.stderr.splitlines() if re.search(r"\w+Warning: ", line)]
    out.warned = warned
    return out


@functools.cache
def _force() -> list[str]:
    """``--force`` where ``run`` has it (so that the harness also runs against older trees)."""
    from flowform_cli.main import _parser

    try:
        with contextlib.redirect_stderr(io.StringIO()):
            _parser().parse_args(["run", "x", "--force"])
    except SystemExit:
        return []
    return ["--force"]


# -- scenario files ------------------------------------------------------------------------
_NUMBER_RE = re.compile(rb"(?<![\w.])-?\d+(?:\.\d*)?(?:e-?\d+)?(?:pi(?:/\d+)?)?(?![\w.])")


def _structural(rng: random.Random, data: object) -> object:
    """Replace, drop or duplicate one node of the parsed scenario."""
    paths: list[tuple[object, object]] = []

    def walk(node: object) -> None:
        if isinstance(node, dict):
            for k in list(node):
                paths.append((node, k))
                walk(node[k])
        elif isinstance(node, list):
            for k in range(len(node)):
                paths.append((node, k))
                walk(node[k])

    walk(data)
    if not paths:
        return data
    parent, key = rng.choice(paths)
    action = rng.random()
    values: list[object] = [10 ** 25, -(10 ** 25), 1e308, float("nan"), float("inf"), 0, -1, 1e-12, 4000,
                            10 ** 6, "x" * rng.choice([1, 200, 5000]), None, True, [], {}, [[1, 2]] * 3,
                            {"a": 1}, [1e300, 1e300], "7pi/4", 2 ** 70]
    if action < 0.6:
        parent[key] = rng.choice(values)  # type: ignore[index]
    elif action < 0.75:
        del parent[key]  # type: ignore[attr-defined, arg-type]
    elif action < 0.9 and isinstance(parent, list):
        parent.insert(key, parent[key])  # type: ignore[arg-type] - the same element twice
    elif isinstance(parent, dict):
        parent[f"{key}x"] = parent[key]  # an unknown key with a plausible name
    else:
        parent[key] = [parent[key]] * 3  # type: ignore[index]
    return data


def _special(rng: random.Random, base: bytes) -> bytes:
    kind = rng.randrange(9)
    if kind == 0:  # deep nesting
        depth = rng.choice([100, 1000, 10000, 100000])
        return b"flow: " + b"[" * depth + b"]" * depth + b"\n"
    if kind == 1:  # alias bomb
        lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
        lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
        return ("\n".join(lines) + "\nflow: *a9\n").encode()
    if kind == 2:  # self-referential alias
        return base + b"\nformation: &f {followers: [*f]}\n"
    if kind == 3:  # duplicate key
        return base + b"\nseed: 4\n" if b"seed:" in base else b"seed: 1\nseed: 2\n" + base
    if kind == 4:  # invalid UTF-8
        pos = rng.randrange(len(base))
        return base[:pos] + rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x00"]) + base[pos:]
    if kind == 5:  # a huge panel count, a tiny tick, a long run, a degenerate robot
        data = yaml.safe_load(base)
        key, value = rng.choice([("panels_per_obstacle", 4000), ("tc", 1e-12), ("duration", 1e300),
                                 ("panels_per_obstacle", 999), ("tc", 1e-300), ("robot", {"radius": 1e-300})])
        data[key] = value
        return yaml.safe_dump(data).encode()
    if kind == 6:  # tabs, control characters, BOM
        return rng.choice([b"\t", b"\x1b[2J", b"\xef\xbb\xbf", b"\r"]) + base
    if kind == 7:  # a huge file
        return base + b"\n# " + b"x" * rng.choice([10 ** 5, 3 * 10 ** 7]) + b"\n"
    # many obstacles, many points
    data = yaml.safe_load(base)
    n = rng.choice([300, 5000])
    data["obstacles"] = [{"points": [[k * 50 + 1, 40], [k * 50 + 2, 40], [k * 50 + 1.5, 41]]} for k in range(n)]
    return yaml.safe_dump(data).encode()


def scenario_case(rng: random.Random) -> bytes:
    """One mutated scenario file (bytes)."""
    base = rng.choice(SCENARIOS).read_bytes()
    pick = rng.random()
    if pick < 0.35:  # numbers replaced by extremes or wrong types
        matches = list(_NUMBER_RE.finditer(base))
        text = base
        for m in sorted(rng.sample(matches, k=min(len(matches), rng.choice([1, 1, 2, 3]))),
                        key=lambda m: -m.start()):
            text = text[:m.start()] + rng.choice(NUMBERS).encode() + text[m.end():]
        return text
    if pick < 0.65:  # the structure changed
        data = yaml.safe_load(base)
        for _ in range(rng.choice([1, 1, 2])):
            data = _structural(rng, data)
        try:
            return yaml.safe_dump(data, allow_unicode=True).encode()
        except (RecursionError, yaml.YAMLError):
            return base
    if pick < 0.85:  # bytes flipped, lines dropped or repeated, truncated
        buf = bytearray(base)
        lines = base.split(b"\n")
        kind = rng.randrange(4)
        if kind == 0:
            for _ in range(rng.randint(1, 5)):
                buf[rng.randrange(len(buf))] = rng.randrange(256)
            return bytes(buf)
        if kind == 1:
            del lines[rng.randrange(len(lines))]
        elif kind == 2:
            k = rng.randrange(len(lines))
            lines.insert(k, lines[k])
        else:
            return base[:rng.randrange(len(base))]
        return b"\n".join(lines)
    return _special(rng, base)


def scenario_argv(rng: random.Random, path: Path, out: Path) -> list[str]:
    if rng.random() < 0.85:
        return ["panels", str(path)] + (["--json"] if rng.random() < 0.3 else [])
    return ["run", str(path), "--bus", "none", "--duration", "0.05", "--quiet", "--out", str(out), *_force()]


# -- recordings ----------------------------------------------------------------------------
def _crafted(rng: random.Random, base: Path, out: Path) -> None:
    """A recording written with the MCAP writer, with one hostile part."""
    from mcap.writer import CompressionType, Writer

    from flowform_protocol import columns, topics
    from flowform_protocol.recording import COLUMNS_ENCODING, read_recording, scenario_json

    rec = read_recording(base)
    scenario = rec.scenario
    run = dict(rec.run)
    kind = rng.randrange(11)
    scenario_text = scenario_json(scenario)
    data_of: Callable[[dict], bytes] = lambda m: json.dumps(m).encode()  # noqa: E731
    keep = rec.messages
    if kind == 0:
        scenario_text = "{not json" if rng.random() < 0.5 else "[" * 100000 + "]" * 100000
    elif kind == 1:
        run.pop(rng.choice(["run_id", "n_robots", "tc"]))
    elif kind == 2:
        run["n_robots"] = rng.choice(["abc", "-1", "99999999999999999999", "0", "1e3"])
    elif kind == 3:  # a hostile scenario: huge panel counts, huge outlines
        s = json.loads(scenario_text)
        choice = rng.randrange(4)
        if choice == 0:
            s["panels_per_obstacle"] = 10 ** 9
        elif choice == 1:
            s["obstacles"][0]["points"] = [[1e300, 1e300], [-1e300, 1e300], [0, -1e300]]
        elif choice == 2:
            s["tc"] = 1e-12
        else:
            s.pop("leader")
        scenario_text = json.dumps(s)
    elif kind == 4:
        data_of = lambda m: b"\xff\xfe not json"  # noqa: E731
    elif kind == 5:
        data_of = lambda m: b"[" * 100000 + b"]" * 100000  # noqa: E731
    elif kind == 6:  # no ticks at all
        keep = {}
    elif kind == 7:
        data_of = lambda m: b"[1, 2, 3]"  # noqa: E731
    elif kind == 8:  # messages with their keys dropped
        data_of = lambda m: json.dumps({k: v for k, v in m.items() if rng.random() < 0.5}).encode()  # noqa: E731
    elif kind == 10:  # poses in columns, some messages with a byte changed (their chunk CRC made for it)
        keep = {t: m for t, m in keep.items() if topics.kind_of(t) != "pose"}
    else:
        scenario = {"name": "x"}
        scenario_text = json.dumps(scenario)
    with open(out, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="flowform")
        schema = writer.register_schema("flowform.any", "jsonschema", b"{}")
        channels = {topic: writer.register_channel(topic, "json", schema) for topic in rec.messages}
        writer.add_metadata("scenario", {"json": scenario_text})
        writer.add_metadata("run", run)
        for topic, msgs in keep.items():
            for tick, m in enumerate(msgs[:200]):
                writer.add_message(channels[topic], tick, data_of(m), tick, tick)
        if kind == 10:
            packed = writer.register_channel("/robot/*/pose", COLUMNS_ENCODING, schema)
            for tick in range(min(200, rec.ticks)):
                data = bytearray(columns.encode([(i, rec.messages[topics.pose(i)][tick])
                                                 for i in range(1, rec.n_robots + 1)]))
                if rng.random() < 0.2:
                    data[rng.randrange(len(data))] = rng.randrange(256)
                writer.add_message(packed, tick, bytes(data), tick, tick)
        writer.finish()


def recording_case(rng: random.Random, out: Path) -> str:
    """Write one corrupted recording to ``out``; returns the kind of corruption."""
    base = rng.choice(RECORDINGS)
    data = bytearray(base.read_bytes())
    pick = rng.random()
    if pick < 0.25:
        out.write_bytes(data[:rng.randrange(len(data))])
        return "truncated"
    if pick < 0.55:
        for _ in range(rng.choice([1, 1, 2, 8])):
            pos = rng.randrange(len(data))
            data[pos] ^= 1 << rng.randrange(8)
        out.write_bytes(data)
        return "flipped"
    if pick < 0.75:
        start = rng.randrange(len(data))
        length = rng.choice([1, 16, 256, 4096, 65536])
        end = min(len(data), start + length)
        already_zero = all(b == 0 for b in data[start:end])
        data[start:end] = bytes(end - start)
        if already_zero:  # zeroing would change nothing: change one byte instead
            data[start] = 0xFF
        out.write_bytes(data)
        return "zeroed"
    _crafted(rng, base, out)
    return "crafted"


def recording_argv(rng: random.Random, path: Path, work: Path) -> list[str]:
    pick = rng.random()
    if pick < 0.35:
        return ["info", str(path)] + (["--json"] if rng.random() < 0.3 else [])
    if pick < 0.6:
        return ["report", str(path)] + (["--json"] if rng.random() < 0.3 else [])
    if pick < 0.85:
        return ["replay", str(path), "--check"]
    if pick < 0.95:
        return ["plot", str(path), "--out", str(work / "figures")]
    return ["view", str(path), "--save", str(work / "view.rrd")]


# -- flags ---------------------------------------------------------------------------------
def _bad_compose(rng: random.Random, path: Path) -> None:
    base = COMPOSE.read_bytes()
    kind = rng.randrange(6)
    if kind == 0:
        path.write_bytes(base[:rng.randrange(len(base))])
    elif kind == 1:
        pos = rng.randrange(len(base))
        path.write_bytes(base[:pos] + b"\xff\xfe" + base[pos:])
    elif kind == 2:
        path.write_bytes(b"services: " + b"[" * 5000 + b"]" * 5000)
    elif kind == 3:
        path.write_bytes(rng.choice([b"", b"- 1\n- 2\n", b"services: 3\n", b"services: {world: {command: 3}}\n",
                                     b"services: {world: {}}\nservices: {}\n"]))
    elif kind == 4:
        data = yaml.safe_load(base)
        data = _structural(rng, data)
        path.write_text(yaml.safe_dump(data))
    else:
        buf = bytearray(base)
        for _ in range(4):
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        path.write_bytes(buf)


def flag_argv(rng: random.Random, work: Path) -> list[str]:
    """A random command line, mostly with bad values (never one that runs long)."""
    num = lambda: rng.choice(FLAG_NUMBERS)  # noqa: E731
    paper = str(ROOT / "scenarios" / "paper.yaml")
    golden = str(RECORDINGS[0])
    command = rng.choice(["run", "run", "run", "up", "bench", "replay", "view", "info", "report", "panels",
                          "plot", "nonsense"])
    if command == "run":
        argv = ["run", rng.choice([paper, paper, str(work / "missing.yaml"), str(work), "/dev/null", "/dev/zero"])]
        argv += ["--bus", rng.choice(["none", "none", "none", "zenoh", "bogus"])]
        argv += ["--duration", rng.choice(["0.03", "0.05", "nan", "-1", "inf", "0", "1e400", "x", "1e-9"])]
        for flag in ("--followers", "--seed", "--tick-timeout"):
            if rng.random() < 0.5:
                argv += [flag, num()]
        if rng.random() < 0.2:
            argv += ["--run-id", rng.choice(["a b", "../x", "ok", "", "x" * 300, "\n"])]
        if rng.random() < 0.2:
            argv += [rng.choice(["--realtime", "--view-save", "--json", "--quiet"])]
            if argv[-1] == "--view-save":
                argv += [str(work / "v.rrd")]
        argv += ["--out", str(work / "run.mcap"), "--quiet", *_force()]
        # a valid zenoh run costs seconds: keep them few
        if "zenoh" in argv and rng.random() < 0.7:
            argv[argv.index("zenoh")] = "none"
        return argv
    if command == "up":
        compose = work / "compose.yaml"
        _bad_compose(rng, compose)
        argv = ["up", "-f", str(compose), "--dry-run"]
        if rng.random() < 0.5:
            argv += ["--scale", rng.choice(["follower=", "follower=x", "follower=-1", "follower=99999999999999",
                                            "nobody=2", "follower", "=3", "follower=2"])]
        return argv
    if command == "bench":
        return ["bench", rng.choice(["panel", "runner", "bus", "preflight", "x"]),
                "--repeats", rng.choice(["0", "-1", "abc", "99999999999999999999", "nan", "1e9"])]
    if command == "replay":
        argv = ["replay", golden, "--check", "--service", rng.choice(["follower", "leader", "x"])]
        return argv + ["--index", rng.choice(["-1", "0", "1", "99999999999999999999", "x", "nan"])]
    if command == "view":
        return ["view", golden, "--save", str(work / "v.rrd"), "--port", num()]
    if command in ("info", "report", "plot"):
        argv = [command, rng.choice([str(work / "missing.mcap"), str(work), "/dev/null", "/dev/zero",
                                     paper, "\u00e9\udcff".encode("utf-8", "surrogateescape").decode("utf-8",
                                                                                                   "replace")])]
        return argv + (["--out", str(work / "figs")] if command == "plot" else [])
    if command == "panels":
        return ["panels", rng.choice([str(work), "/dev/zero", "/dev/null", str(RECORDINGS[0])])]
    return [rng.choice(["nonsense", "--bogus", "run", ""])]


# -- the harness ---------------------------------------------------------------------------
@dataclass
class Tally:
    name: str
    cases: int = 0
    verdicts: Counter = field(default_factory=Counter)
    codes: Counter = field(default_factory=Counter)
    accepted_changed: int = 0
    examples: dict[str, list[str]] = field(default_factory=dict)
    seconds: float = 0.0

    def add(self, outcome: Outcome, note: str = "") -> str:
        verdict = outcome.verdict()
        self.cases += 1
        self.verdicts[verdict] += 1
        self.codes[outcome.code] += 1
        self.seconds += outcome.seconds
        if verdict != "ok":
            detail = outcome.traceback or ("hung" if outcome.hung else
                                           (outcome.warned[0] if verdict == "warning" else outcome.stderr.strip()))
            self.examples.setdefault(verdict, [])
            if len(self.examples[verdict]) < 5:
                self.examples[verdict].append(f"{' '.join(outcome.argv)[:160]} ({note}): {detail[:300]}")
        return verdict

    def line(self) -> str:
        bad = {k: v for k, v in self.verdicts.items() if k != "ok"}
        return (f"{self.name}: {self.cases} cases in {self.seconds:.0f} s; tracebacks {bad.get('traceback', 0)}, "
                f"hangs {bad.get('hang', 0)}, internal errors {bad.get('internal', 0)}, "
                f"multi-line errors {bad.get('multi-line', 0)}, "
                f"warnings {bad.get('warning', 0)}, changed recordings accepted {self.accepted_changed}; "
                f"exit codes {dict(sorted(self.codes.items(), key=lambda kv: str(kv[0])))}")


def fuzz_scenarios(count: int, seed: int, work: Path, timeout: float = 60.0) -> Iterator[tuple[Outcome, str]]:
    rng = random.Random(seed)
    for k in range(count):
        path = work / f"scenario-{k}.yaml"
        path.write_bytes(scenario_case(rng))
        argv = scenario_argv(rng, path, work / "run.mcap")
        yield run_in_process(argv, timeout), path.name
        path.unlink()


def fuzz_recordings(count: int, seed: int, work: Path, timeout: float = 60.0) -> Iterator[tuple[Outcome, str]]:
    rng = random.Random(seed)
    for k in range(count):
        path = work / f"recording-{k}.mcap"
        kind = recording_case(rng, path)
        argv = recording_argv(rng, path, work)
        outcome = run_in_process(argv, timeout)
        note = kind
        if kind in ("flipped", "zeroed") and argv[0] == "info" and outcome.code == 0:
            from flowform_protocol.recording import read_recording

            if not read_recording(path).truncated:
                note = "changed-accepted"
        yield outcome, note
        path.unlink()


def fuzz_flags(count: int, seed: int, work: Path, timeout: float = 60.0) -> Iterator[tuple[Outcome, str]]:
    rng = random.Random(seed)
    for _ in range(count):
        argv = flag_argv(rng, work)
        yield run_in_process(argv, timeout), "flags"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flowform_cli.fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=5000)
    parser.add_argument("--recordings", type=int, default=1000)
    parser.add_argument("--flags", type=int, default=300)
    parser.add_argument("--subprocess", type=int, default=20, help="cases of each family run as real processes")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=60.0,
                        help="CPU seconds (in process; wall seconds for real processes) before a case is a hang")
    parser.add_argument("-v", "--verbose", action="store_true", help="print every case that is not fine")
    parser.add_argument("--bus", type=int, default=3, metavar="RUNS",
                        help="runs under a rogue Zenoh session sending rejectable frames on every key")
    parser.add_argument("--bus-frames", type=int, default=300, help="frames the rogue sends per run")
    parser.add_argument("--kills", type=int, default=20, help="SIGKILL trials (the faults path)")
    parser.add_argument("--stops", type=int, default=10, help="SIGSTOP trials (the faults path)")
    parser.add_argument("--tick-timeout", type=float, default=3.0, help="the faults path's --tick-timeout, s")
    parser.add_argument("--only", choices=["scenarios", "recordings", "flags", "subprocess", "bus", "faults"],
                        action="append",
                        help="run only these families (repeatable)")
    parser.add_argument("--progress", type=int, default=0, metavar="N", help="print the counts every N cases")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="flowform-fuzz-"))
    try:
        families = [("scenario files", fuzz_scenarios, args.scenarios), ("recordings", fuzz_recordings,
                                                                        args.recordings),
                    ("flags", fuzz_flags, args.flags)]
        only = set(args.only or ["scenarios", "recordings", "flags", "subprocess", "bus", "faults"])
        families = [f for f, key in zip(families, ["scenarios", "recordings", "flags"], strict=True) if key in only]
        for name, gen, count in families:
            tally = Tally(name)
            for outcome, note in gen(count, args.seed, work, args.timeout):
                if args.progress and tally.cases and tally.cases % args.progress == 0:
                    print(f"  ... {tally.line()}", flush=True)
                verdict = tally.add(outcome, note)
                if note == "changed-accepted":
                    tally.accepted_changed += 1
                if args.verbose and verdict != "ok":
                    print(f"  {verdict}: {' '.join(outcome.argv)[:200]}: "
                          f"{(outcome.traceback or outcome.stderr).strip()[:300]}", flush=True)
            print(tally.line(), flush=True)
            for verdict, examples in tally.examples.items():
                for example in examples:
                    print(f"  e.g. {verdict}: {example}", flush=True)
        # the same generators through real processes
        tally = Tally("real processes")
        rng = random.Random(args.seed + 1)
        for k in range(args.subprocess if "subprocess" in only else 0):
            path = work / f"sub-{k}.yaml"
            path.write_bytes(scenario_case(rng))
            tally.add(run_subprocess(scenario_argv(rng, path, work / "run.mcap"), args.timeout), "scenario")
            rec = work / f"sub-{k}.mcap"
            kind = recording_case(rng, rec)
            tally.add(run_subprocess(recording_argv(rng, rec, work), args.timeout), kind)
            tally.add(run_subprocess(flag_argv(rng, work), args.timeout), "flags")
        print(tally.line(), flush=True)
        for verdict, examples in tally.examples.items():
            for example in examples:
                print(f"  e.g. {verdict}: {example}", flush=True)
        if "bus" in only:
            _bus_path(args, work)
        if "faults" in only:
            from flowform_cli.fuzz_faults import fuzz_faults, summary

            trials = fuzz_faults(args.kills, args.stops, args.seed, work / "faults", args.tick_timeout)
            for trial in trials:
                print(f"  {'ok' if trial.ok else 'FAIL'} {trial.line()}", flush=True)
            print(summary(trials, args.tick_timeout), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def _bus_path(args: argparse.Namespace, work: Path) -> None:
    """Runs under a rogue session (flowform_cli/fuzz_bus.py): each must end as a clean run."""
    from flowform_cli.fuzz_bus import fuzz_bus_run

    passed = 0
    for k in range(args.bus):
        outcome = fuzz_bus_run(args.seed * 1000 + k, work / f"bus-{k}", args.bus_frames)
        passed += outcome.ok
        sent = sum(outcome.sent.values())
        print(f"  bus run {k}: {sent} rogue frames on {len(outcome.keys)} keys ({outcome.sent}); refused "
              f"{outcome.rejected}; run ok {outcome.result.ok}, recording equals the clean one "
              f"{outcome.same_bytes}, tracebacks {len(outcome.tracebacks)}"
              + (f"; errors {outcome.result.errors[:2]}" if outcome.result.errors else ""), flush=True)
    print(f"bus: {passed}/{args.bus} runs under a rogue session ended as a clean run, byte for byte", flush=True)


if __name__ == "__main__":
    sys.exit(main())
