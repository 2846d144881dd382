"""Recordings replay bit for bit on any CPU: tests that catch a CPU dependence on this one machine.

A recorded number must not depend on which variant of a library function the CPU picks.  The
variants this machine can be made to pick instead of its own, each in a child process:

    numpy-baseline   NPY_DISABLE_CPU_FEATURES: numpy's SIMD loops beyond its baseline off
    glibc-sse2       GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F: the C library's libm
                     then runs its SSE2 sin, cos, exp, log, pow instead of its FMA ones
    numba-generic    NUMBA_CPU_NAME=generic: the kernels compiled for the baseline x86-64
    blas-1-thread,   BLAS thread counts (threadpoolctl)
    blas-2-threads
    blas-trapped     every BLAS / LAPACK entry point ends the process (tests/blas_trap.py)

Under each, every recording (fresh ones, made once per session in the default environment,
and the committed goldens) must replay as ``flowform replay FILE --check`` replays it
(tests/replay_all.py calls the CLI's ``check_file``), and a recording made under a variant
must be byte-identical to the default one.  A quick test reads the recorded path's source for
what gives other bits on other CPUs (matrix products, numpy.linalg, the C library's and
numpy's transcendental functions, ``**``).

OPENBLAS_CORETYPE and OPENBLAS_L2_SIZE are left as the environment has them.
"""

from __future__ import annotations

import ast
import filecmp
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import blas_trap
import pytest
import replay_all
import yaml
from conftest import ROOT

TESTS = Path(__file__).resolve().parent
PYTHON = sys.executable
#: Environment variables no variant may change (they pick OpenBLAS's kernels: the CI's to set).
UNTOUCHED = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
GOLDEN = sorted((ROOT / "recordings").glob("*.mcap"))
#: A child's time limit, s (the numba-generic one compiles every kernel afresh).
CHILD_TIMEOUT = 900


def cpu_flags() -> set[str]:
    """The CPU's flags (/proc/cpuinfo), empty where there is no such file."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return set(line.split(":", 1)[1].split())
    return set()


def child_env(**changes: str) -> dict[str, str]:
    """This process's environment with ``changes``; the UNTOUCHED variables as they are."""
    env = {**os.environ, **changes}
    assert all(env.get(k) == os.environ.get(k) for k in UNTOUCHED), "a variant must not set OPENBLAS_*"
    return env


def skip_or_fail(reason: str) -> None:
    """Skip, or under CI (CI=true) fail: a check CI is meant to run is never silently dropped."""
    if IN_CI:
        pytest.fail(f"{reason} (CI=true: not skipped)")
    pytest.skip(reason)


# -- recordings ------------------------------------------------------------------------------

def flowform_run(*args: str | Path) -> None:
    """``flowform run ARGS --quiet --force`` in this process; exit code 0, or 1 (ended by time-out).
    The signal handlers main() installs are put back."""
    from flowform_cli.main import main

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = main(["run", *map(str, args), "--quiet", "--force"])
    finally:
        for s, handler in handlers.items():
            signal.signal(s, handler)
    assert code in (0, 1), f"flowform run {' '.join(map(str, args))}: exit code {code}"


def derived_scenario(folder: Path, name: str, change) -> Path:
    """scenarios/paper.yaml with ``change(data)`` applied, written to ``folder/name.yaml``."""
    data = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())
    data["name"] = name
    change(data)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


#: Each fresh recording: the scenario and its overrides (run in process unless it says --bus).
FRESH = {
    "paper-3s": ["scenarios/paper.yaml", "--bus", "none", "--duration", "3"],
    "walls-3s": ["scenarios/walls.yaml", "--bus", "none", "--duration", "3"],
    "cascade10-1s": ["scenarios/paper.yaml", "--bus", "none", "--followers", "9", "--duration", "1"],
    # a moving obstacle (the cart: the leader's field re-solved every tick; replayed tick by tick)
    "crossing-2s": ["scenarios/crossing.yaml", "--bus", "none", "--duration", "2"],
    # irregular outlines, five merged into two bodies (shapely), panelled along their offset
    "clutter-2s": ["scenarios/clutter.yaml", "--bus", "none", "--duration", "2"],
    # the potential-field leader (no scenario file has it: the paper's with leader.planner apf)
    "apf-2s": ["{apf}", "--bus", "none", "--duration", "2"],
    # real processes over Zenoh on loopback
    "paper-bus-2s": ["scenarios/paper.yaml", "--duration", "2"],
}


@pytest.fixture(scope="module")
def workdir():
    """This module's folder: its own, not pytest's basetemp, which another pytest session of the
    same user may prune (it keeps the newest three) while this one still runs."""
    with tempfile.TemporaryDirectory(prefix="flowform-portable-") as folder:
        yield Path(folder)


@pytest.fixture(scope="module")
def fresh(workdir: Path) -> dict[str, Path]:
    """The FRESH recordings, made once in this (the default) environment: name -> path."""
    folder = workdir / "fresh"
    folder.mkdir()
    apf = derived_scenario(folder, "paper-apf", lambda d: d["leader"].update(planner="apf"))
    out = {}
    for name, args in FRESH.items():
        args = [str(apf) if a == "{apf}" else str(ROOT / a) if a.startswith("scenarios/") else a for a in args]
        out[name] = folder / f"{name}.mcap"
        flowform_run(*args, "--out", out[name], "--run-id", f"portable-{name}")
    return out


@pytest.fixture(scope="module")
def recordings(fresh: dict[str, Path]) -> list[Path]:
    """Every recording the variants replay: the fresh ones, then the goldens."""
    return [*fresh.values(), *GOLDEN]


@pytest.fixture(scope="module")
def filterpy_recording(workdir: Path) -> Path:
    """One second of the paper scenario with the filterpy reference estimator: numerics
    "per-machine" (it calls BLAS by design), the trap's positive control."""
    folder = workdir / "filterpy"
    folder.mkdir()
    scenario = derived_scenario(folder, "paper-filterpy", lambda d: d["estimator"].update(implementation="filterpy"))
    out = folder / "paper-filterpy-1s.mcap"
    flowform_run(scenario, "--bus", "none", "--duration", "1", "--out", out, "--run-id", "portable-filterpy")
    return out


# -- the BLAS trap ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def trap(workdir: Path) -> Path:
    """The LD_PRELOAD library of tests/blas_trap.py, built once."""
    if not blas_trap.openblas_libraries():
        skip_or_fail("no bundled OpenBLAS found (numpy.libs / scipy.libs): the trap has nothing to trap")
    if blas_trap.compiler() is None:
        skip_or_fail("no C compiler (gcc, cc, $CC) to build the BLAS trap")
    return blas_trap.build(workdir / "blas-trap")


def trapped_env(library: Path) -> dict[str, str]:
    preload = " ".join(p for p in (str(library), os.environ.get("LD_PRELOAD", "")) if p)
    return child_env(LD_PRELOAD=preload)


#: A child's code before the trap is armed: numpy's import runs a float32 dot.
ARMED = "import sys, numpy; sys.path.insert(0, {tests!r}); import blas_trap; blas_trap.arm()\n"


def run_trapped(library: Path, code: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-c", ARMED.format(tests=str(TESTS)) + code], env=trapped_env(library),
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.slow
def test_the_trap_covers_every_openblas_symbol_numpy_and_scipy_bind_to():
    libraries = blas_trap.openblas_libraries()
    if not libraries:
        skip_or_fail("no bundled OpenBLAS found (numpy.libs / scipy.libs)")
    trapped = set(blas_trap.trapped_symbols(libraries))
    bound = blas_trap.openblas_imports_of_numpy_and_scipy(libraries)
    assert len(trapped) > 1000 and bound
    untrapped = sorted(n for n in bound - trapped if not blas_trap.HOUSEKEEPING.match(n))
    assert not untrapped, f"numpy / scipy bind to OpenBLAS symbols the trap misses: {untrapped[:20]}"


@pytest.mark.slow
@pytest.mark.parametrize(("code", "symbol"), [
    ("numpy.ones((3, 3)) @ numpy.ones(3)", "dgemv"),
    ("numpy.dot(numpy.ones(100), numpy.ones(100))", "ddot"),
    ("numpy.linalg.solve(numpy.eye(3) + 1.0, numpy.ones(3))", ""),  # (its first call: a dcopy)
    ("import scipy.linalg; scipy.linalg.lu_factor(numpy.eye(3) + 1.0)", "getrf"),
], ids=["matmul", "dot", "numpy-solve", "scipy-lu"])
def test_the_trap_ends_a_process_that_calls_blas_or_lapack(trap, code, symbol):
    done = run_trapped(trap, code)
    assert done.returncode == blas_trap.TRAP_EXIT, (done.returncode, done.stderr[-2000:])
    line = next((x for x in done.stderr.splitlines() if x.startswith(blas_trap.TRAP_MESSAGE)), "")
    called = line.removeprefix(blas_trap.TRAP_MESSAGE)
    assert called in blas_trap.trapped_symbols() and symbol in called, done.stderr[-2000:]


@pytest.mark.slow
def test_the_trap_lets_a_process_that_calls_neither_run(trap):
    code = ("import scipy.linalg, numba, flowform_cli.replay, flowform.fpmath as fm\n"
            "x = numpy.linspace(0.0, 1.0, 1000)\n"
            "print(float(numpy.sqrt(x).sum() + (x * x).sum() + fm.sin(x).sum()))\n")
    done = run_trapped(trap, code)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])


@pytest.mark.slow
def test_the_trap_catches_the_filterpy_estimator(trap, filterpy_recording):
    """The positive control on the real path: the filterpy reference calls BLAS / LAPACK, so
    its replay dies under the trap (which is why the trap variant leaves such recordings out)."""
    assert replay_all.per_machine(filterpy_recording)
    done = subprocess.run([PYTHON, str(TESTS / "replay_all.py"), "--trap", str(filterpy_recording)],
                          env=trapped_env(trap), cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == blas_trap.TRAP_EXIT, (done.returncode, done.stdout[-1000:], done.stderr[-2000:])
    assert blas_trap.TRAP_MESSAGE in done.stderr


# -- variants --------------------------------------------------------------------------------

def numpy_dispatch_found() -> list[str]:
    """numpy's SIMD targets beyond its baseline that this CPU has (what NPY_DISABLE_CPU_FEATURES
    may name: numpy refuses a baseline or unknown one)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [t for t in __cpu_dispatch__ if __cpu_features__.get(t)]


def glibc_tunables() -> str:
    ours = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"
    return ":".join(v for v in (os.environ.get("GLIBC_TUNABLES", ""), ours) if v)


VARIANTS = ["numpy-baseline", "glibc-sse2", "numba-generic", "blas-1-thread", "blas-2-threads", "blas-trapped"]


def variant(name: str, request: pytest.FixtureRequest) -> tuple[dict[str, str], list[str]]:
    """The child environment and replay_all.py flags of a variant (skipped where it cannot run)."""
    if name == "numpy-baseline":
        found = numpy_dispatch_found()
        if not found:
            pytest.skip("numpy finds no SIMD target beyond its baseline on this CPU: the variant is the default")
        return child_env(NPY_DISABLE_CPU_FEATURES=" ".join(found)), []
    if name == "glibc-sse2":
        if not X86 or platform.libc_ver()[0] != "glibc":
            libc = platform.libc_ver()[0] or "no glibc"
            pytest.skip(f"glibc's x86 hwcaps tunable: not on {platform.machine()} / {libc}")
        return child_env(GLIBC_TUNABLES=glibc_tunables()), []
    if name == "numba-generic":
        if not X86:
            pytest.skip(f"NUMBA_CPU_NAME=generic is the baseline x86-64: not on {platform.machine()}")
        return child_env(NUMBA_CPU_NAME="generic"), []
    if name.startswith("blas-") and name.endswith(("thread", "threads")):
        pytest.importorskip("threadpoolctl", reason="threadpoolctl (the dev extras) sets BLAS thread counts")
        return child_env(), ["--threads", name.split("-")[1]]
    if name == "blas-trapped":
        library = request.getfixturevalue("trap")
        # The filterpy reference estimator calls BLAS by design (environment numerics
        # "per-machine", or a recording from before the record whose scenario has no
        # estimator.implementation): replay_all.py leaves such recordings out here.
        return trapped_env(library), ["--trap", "--skip-per-machine"]
    raise AssertionError(name)


_DEFAULT: dict[Path, dict] = {}


def in_default_environment(path: Path) -> str:
    """How ``path`` replays in this process (the default environment), for a failure's message."""
    if path not in _DEFAULT:
        _DEFAULT[path] = replay_all.replay(path)
    verdict = _DEFAULT[path]
    if verdict["ok"]:
        return "replays in the default environment: a CPU dependence"
    why = verdict.get("difference") or verdict.get("error") or "nothing compared"
    return f"fails in the default environment too ({why}): not this variant's doing"


def check_effect(name: str, child: dict, here: dict) -> None:
    """That the variant changed what it is meant to change (else the test would prove nothing):
    ``child`` and ``here`` are replay_all.probe() of the child and of this process."""
    if name == "numpy-baseline":
        assert child["numpy_dispatch_in_use"] == [], child
        if child["numpy_exp"] != here["numpy_exp"]:
            return
        # numpy's float64 exp has an AVX-512F loop (other bits than its baseline one): with it
        # gone the bits must change; without AVX-512 there may be nothing to see
        assert "avx512f" not in cpu_flags(), "NPY_DISABLE_CPU_FEATURES changed nothing: numpy's exp gave the same bits"
        warnings.warn("numpy-baseline: numpy's exp gives the same bits without its SIMD loops on this CPU",
                      stacklevel=1)
    elif name == "glibc-sse2":
        if child["libm_sin"] != here["libm_sin"]:
            return
        assert "fma" not in cpu_flags(), "GLIBC_TUNABLES changed nothing: math.sin gave the same bits"
        warnings.warn("glibc-sse2: no FMA on this CPU, math.sin gives the same bits with the tunable", stacklevel=1)
    elif name == "numba-generic":
        assert child["numba_cpu"] == "generic", child
    elif name.startswith("blas-") and "thread" in name:
        threads = int(name.split("-")[1])  # (OpenBLAS may run fewer where the CPU has fewer cores)
        expected = {threads, min(threads, os.cpu_count() or 1)}
        assert child["blas_threads"] and all(n in expected for n in child["blas_threads"]), child


@pytest.mark.slow
@pytest.mark.parametrize("name", VARIANTS)
def test_every_recording_replays_bit_for_bit_under(name, recordings, request):
    """One child per variant replays every recording (tests/replay_all.py: the CLI's check,
    ``check_file``: by steps, the floats bit for bit, else tick by tick comparing bytes)."""
    env, flags = variant(name, request)
    done = subprocess.run([PYTHON, str(TESTS / "replay_all.py"), *flags, *map(str, recordings)], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=CHILD_TIMEOUT, check=False)
    items = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    started = [item["start"] for item in items if "start" in item]
    if done.returncode == blas_trap.TRAP_EXIT:
        called = [x for x in done.stderr.splitlines() if x.startswith(blas_trap.TRAP_MESSAGE)]
        pytest.fail(f"{name}: {called[-1] if called else 'the trap fired'} while replaying "
                    f"{started[-1] if started else 'before any replay'} (BLAS_TRAP_ABORT=1 and "
                    "python -X faulthandler show where)")
    assert done.returncode == 0, f"{name}: exit code {done.returncode}: {done.stderr[-3000:]}"
    probe = next(item["probe"] for item in items if "probe" in item)
    check_effect(name, probe, replay_all.probe())
    verdicts = {Path(item["path"]): item for item in items if "path" in item}
    assert set(verdicts) == set(recordings), f"{name}: no verdict for {set(recordings) - set(verdicts)}"
    skipped = [p for p, v in verdicts.items() if "skipped" in v]
    assert not set(skipped) & set(recordings[:len(FRESH)]), f"{name}: fresh recordings left out: {skipped}"
    failed = [f"{p.name}: {v.get('difference') or v.get('error') or 'nothing compared'} "
              f"[{in_default_environment(p)}]" for p, v in verdicts.items() if "skipped" not in v and not v["ok"]]
    assert not failed, f"{name}: {len(failed)} of {len(verdicts)} recordings differ:\n" + "\n".join(failed)


#: A child that records: numpy imported (and the trap armed, with "trap"), then flowform's main.
RECORD = ("import sys, numpy\n"
          "if sys.argv[1] == 'trap':\n"
          "    sys.path.insert(0, sys.argv[2]); import blas_trap; blas_trap.arm()\n"
          "from flowform_cli.main import main\n"
          "sys.exit(main(sys.argv[3:]))\n")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["glibc-sse2", "numpy-baseline", "numba-generic", "blas-trapped"])
def test_a_recording_made_under_a_variant_is_byte_identical(name, fresh, request, workdir):
    """The paper's 3 s recorded under the variant: the same bytes as the default recording (a
    recording holds no time or host; the run id is given)."""
    env, flags = variant(name, request)
    out = workdir / f"paper-3s-{name}.mcap"
    done = subprocess.run([PYTHON, "-c", RECORD, "trap" if "--trap" in flags else "-", str(TESTS), "run",
                           *FRESH["paper-3s"], "--out", str(out), "--run-id", "portable-paper-3s", "--quiet"],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=CHILD_TIMEOUT, check=False)
    assert done.returncode in (0, 1), f"{name}: exit code {done.returncode}: {done.stderr[-3000:]}"
    assert filecmp.cmp(out, fresh["paper-3s"], shallow=False), f"{name}: the recording differs from the default one"


# -- the recorded path's source --------------------------------------------------------------

#: numpy functions that go through BLAS (the dot functions, matmul, LAPACK's lstsq).
NUMPY_BLAS = {"dot", "inner", "vdot", "tensordot", "einsum", "einsum_path", "matmul", "vecdot", "matvec", "vecmat",
              "convolve", "correlate", "cov", "corrcoef", "polyfit"}
#: numpy ufuncs with CPU-dispatched (SIMD) loops, other bits on other CPUs (the first row: the
#: brief's list; the rest the same family).  flowform.fpmath has sin, cos, arctan, arctan2, exp,
#: expm1, tanh, log, hypot.
NUMPY_TRANSCENDENTAL = {"sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "exp", "expm1", "log", "log1p",
                        "log2", "log10", "power", "tanh", "sinh", "cosh", "hypot",
                        "arcsinh", "arccosh", "arctanh", "exp2", "cbrt", "float_power", "logaddexp", "logaddexp2",
                        "sinc", "angle"}
#: The C library's CPU-dispatched functions (glibc's FMA / SSE2 variants), through math.
MATH_TRANSCENDENTAL = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "exp", "expm1", "log", "log1p", "log2",
                       "log10", "pow", "tanh", "sinh", "cosh", "hypot", "asinh", "acosh", "atanh", "exp2", "cbrt"}
#: Random-number methods whose samplers call the C library's exp / log (numpy's ziggurat, the
#: random module's gauss): flowform.randomness.standard_normal draws normals portably.
SAMPLERS = {"normal", "standard_normal", "lognormal", "exponential", "standard_exponential", "gamma", "standard_gamma",
            "beta", "chisquare", "vonmises", "multivariate_normal", "laplace", "logistic", "gumbel", "weibull",
            "rayleigh", "wald", "poisson", "binomial", "geometric", "standard_t", "standard_cauchy", "pareto",
            "gauss", "normalvariate", "lognormvariate", "expovariate", "vonmisesvariate", "gammavariate",
            "betavariate", "paretovariate", "weibullvariate"}


def recorded_path_sources() -> list[Path]:
    """The modules every recorded number goes through: flowform/ (but estimator.py, the filterpy
    reference: per-machine by design), protocol/, services/, and of flowform_cli/ the runner and
    the replay (the rest of it, plots, reports, benchmarks, and flowform_rerun/ record nothing)."""
    files = [p for top in ("flowform", "protocol", "services") for p in sorted((ROOT / top).rglob("*.py"))]
    files = [p for p in files if p != ROOT / "flowform" / "estimator.py"]
    return files + [ROOT / "flowform_cli" / n for n in ("replay.py", "replay_steps.py", "runner.py")]


def _aliases(tree: ast.AST) -> dict[str, str]:
    """Local name -> the module or object it was imported as (``np`` -> ``numpy``), from every
    import of the module, function-level ones too."""
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                names[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                names[a.asname or a.name] = f"{node.module}.{a.name}"
    return names


def _qualified(node: ast.AST, aliases: dict[str, str]) -> str | None:
    """``np.linalg.solve`` -> ``numpy.linalg.solve``; None for anything not rooted at an import."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name) or node.id not in aliases:
        return None
    return ".".join([aliases[node.id], *reversed(parts)])


def _why(name: str, call: ast.Call | None) -> str | None:
    """Why the qualified ``name`` (used, or called as ``call``) gives CPU-dependent bits, or None."""
    p = name.split(".")
    if p[0] == "numpy" and len(p) >= 2:
        if p[1] in NUMPY_BLAS:
            return "BLAS"
        if p[1] in NUMPY_TRANSCENDENTAL:
            return "numpy's CPU-dispatched loops: use flowform.fpmath"
        if p[1] == "linalg" and len(p) >= 3 and p[2] != "LinAlgError":
            with_axis = call is not None and (any(k.arg == "axis" for k in call.keywords) or len(call.args) >= 3)
            return None if p[2] == "norm" and with_axis else "BLAS / LAPACK: use flowform.linalg"
        if p[1] == "random" and len(p) >= 3 and p[2] in SAMPLERS:
            return "numpy's sampler calls the C library's exp / log: use flowform.randomness"
    if p[0] == "scipy" and len(p) >= 2 and p[1] == "linalg":
        return "BLAS / LAPACK: use flowform.linalg"
    if p[0] == "math" and len(p) == 2 and p[1] in MATH_TRANSCENDENTAL:
        return "the C library's CPU-dispatched variants: use flowform.fpmath"
    if p[0] == "random" and len(p) == 2 and p[1] in SAMPLERS:
        return "the random module's sampler calls the C library's log / cos"
    return None


def offenders(path: Path, where: str | None = None) -> list[str]:
    """``file:line: what (why)`` for each use in ``path`` (shown as ``where``, by default its
    path in the repository) of what gives other bits on other CPUs."""
    tree = ast.parse(path.read_text(), str(path))
    aliases = _aliases(tree)
    parent = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    where = where or path.relative_to(ROOT).as_posix()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
            found.append((node.lineno, "@ (matrix product: BLAS)"))
        if not isinstance(node, (ast.Attribute, ast.Name)) or not isinstance(node.ctx, ast.Load):
            continue
        up = parent.get(node)
        if isinstance(up, ast.Attribute) and up.value is node:
            continue  # part of a longer name: judged as that
        call = up if isinstance(up, ast.Call) and up.func is node else None
        name = _qualified(node, aliases)
        if name is not None:
            why = _why(name, call)
            if why:
                found.append((node.lineno, f"{name} ({why})"))
        elif isinstance(node, ast.Attribute) and call is not None:
            getter = isinstance(node.value, ast.Call) and not node.value.args and not node.value.keywords
            if getter:
                continue  # a module's or an object's getter, ``_kernels().dot(x, y)``: not an array
            if node.attr == "dot":
                found.append((node.lineno, ".dot() (ndarray.dot: BLAS)"))
            elif node.attr in SAMPLERS:
                found.append((node.lineno, f".{node.attr}() (a sampler that calls the C library's exp / log: "
                                           "use flowform.randomness)"))
    return [f"{where}:{line}: {what}" for line, what in sorted(found)]


def power_operators(path: Path, where: str | None = None) -> list[str]:
    """``file:line: expression`` for each ``**`` in ``path`` (shown as ``where``) but of two
    integer literals."""
    tree = ast.parse(path.read_text(), str(path))
    where = where or path.relative_to(ROOT).as_posix()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            if all(isinstance(x, ast.Constant) and type(x.value) is int for x in (node.left, node.right)):
                continue  # an exact integer
            found.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.AugAssign) and isinstance(node.op, ast.Pow):
            found.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
    return sorted(found)


def test_the_variants_replay_as_the_cli_does():
    """replay_all.py calls the CLI's check_file: by steps (the floats bit for bit), else tick by
    tick comparing bytes (strict: a signed zero, an integer for a float, is a difference)."""
    import inspect

    from flowform_cli import main, replay

    assert "check_file(" in inspect.getsource(main._cmd_replay)
    assert "check_file(" in inspect.getsource(replay_all.replay)
    assert inspect.signature(replay.check_in_process).parameters["strict"].default is True
    assert "check_in_process(recording, scenario=scenario)" in inspect.getsource(replay.check_file)


def test_the_checker_finds_what_it_looks_for(tmp_path):
    source = ("import math\nimport numpy as np\nimport scipy.linalg\nfrom numpy.linalg import norm, solve\n"
              "from numpy import arctan2 as at\n"
              "a = np.ones((2, 2)) @ np.ones(2)\nb = np.dot(a, a)\nc = np.linalg.solve(a, a)\n"
              "d = norm(a, axis=0) + np.linalg.norm(a, axis=-1)\ne = norm(a)\nf = math.sin(1.0) + np.exp(a)\n"
              "g = scipy.linalg.lu_factor(a)\nh = a.dot(a)\ni = at(a, a)\nj = rng.normal(size=3)\n"
              "k = np.sqrt(a) + math.sqrt(2.0) + np.floor(a) + abs(a).sum()\n"
              "try:\n    solve(a, a)\nexcept np.linalg.LinAlgError:\n    pass\n"
              "m = 2 ** 63 + 2.0 ** 2\na @= a\nn = _k().dot(a, a) + _k().normal(0)\n")
    path = tmp_path / "x.py"
    path.write_text(source)
    found = offenders(path, "x.py")
    assert sorted({int(line.split(":")[1]) for line in found}) == [6, 7, 8, 10, 11, 12, 13, 14, 15, 18, 22], found
    assert power_operators(path, "x.py") == ["x.py:21: 2.0 ** 2"]


def test_the_recorded_path_has_no_blas_and_no_cpu_dispatched_transcendental():
    """No matrix product, numpy.linalg (but norm along an axis and LinAlgError), scipy.linalg,
    numpy's or the C library's transcendental functions, or C-library samplers in the modules
    that compute recorded numbers: each gives other bits on another CPU."""
    sources = recorded_path_sources()
    assert len(sources) > 30
    found = [line for path in sources for line in offenders(path)]
    assert not found, f"{len(found)} CPU-dependent uses on the recorded path:\n" + "\n".join(found)


def test_the_recorded_path_has_no_power_operator():
    """``x ** y`` on a Python float or a numpy scalar is the C library's pow, CPU-dispatched like
    its sin (glibc's FMA and SSE2 pow differ, even for y = 2: pow(x, 2.0) is not always x * x);
    on an array numpy's power, whose loops are dispatched too (but for ** 2, ** 0.5, exact).
    Write ``x * x``, ``np.sqrt(x)``, or flowform.fpmath's exp and log."""
    found = [line for path in recorded_path_sources() for line in power_operators(path)]
    assert not found, f"{len(found)} uses of ** on the recorded path:\n" + "\n".join(found)
