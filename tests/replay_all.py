"""Replay recordings as ``flowform replay FILE --check`` does, all in one process: one JSON line
per file on stdout.  Run by tests/test_portable.py as a child under each variant of the
environment (CPU features off, other C-library variants, other BLAS thread counts, BLAS
trapped).

    python tests/replay_all.py [--threads N] [--trap] [--skip-per-machine] FILE...

First line ``{"probe": {...}}``: what this process runs with (numpy's SIMD targets in use,
numba's CPU, BLAS threads) and hashes of the C library's and numpy's sin / exp on fixed inputs
(:func:`probe`), so that the caller can tell the variant took effect.  Then per file,
``{"start": PATH}`` before its replay (a process the trap ends names the file it was in) and
``{"path": PATH, "ok": ..., "difference": ..., "compared": ..., "how": ..., "error": ...}``
after it, or ``{"path": PATH, "skipped": WHY}``.

``--trap``: the process runs under tests/blas_trap.py's LD_PRELOAD library; it is armed right
after ``import numpy`` (numpy's import runs a float32 dot), before anything else is imported.
``--skip-per-machine``: leave out the recordings whose numerics depend on the CPU by design
(the filterpy reference estimator, which calls BLAS: environment ``numerics: per-machine``, or
no environment record and a scenario without ``estimator.implementation``).
``--threads N``: every replay inside ``threadpoolctl.threadpool_limits(N)``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import random
import struct
import sys
from pathlib import Path

import numpy as np


def probe() -> dict:
    """What this process computes with: numpy's dispatch targets found and in use, numba's
    target CPU, the BLAS thread counts (threadpoolctl, when installed), and a hash of
    ``math.sin`` / ``math.exp`` (the C library) and of ``np.sin`` / ``np.exp`` (numpy's loops)
    over 10 000 seeded inputs each."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    rng = random.Random(20240601)
    xs = [rng.uniform(-100.0, 100.0) for _ in range(10_000)]
    array = np.array(xs)

    def digest(values) -> str:
        return hashlib.sha256(struct.pack(f"<{len(values)}d", *values)).hexdigest()[:16]

    out = {
        "numpy_dispatch_in_use": [t for t in __cpu_dispatch__ if __cpu_features__.get(t)],
        "libm_sin": digest([math.sin(x) for x in xs]),
        "libm_exp": digest([math.exp(x) for x in xs]),
        "numpy_sin": digest(np.sin(array).tolist()),
        "numpy_exp": digest(np.exp(array).tolist()),
    }
    try:
        import numba

        out["numba_cpu"] = numba.config.CPU_NAME or "host"
    except ImportError:
        out["numba_cpu"] = None
    try:
        from threadpoolctl import threadpool_info

        out["blas_threads"] = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    except ImportError:
        out["blas_threads"] = None
    return out


def per_machine(path: Path) -> bool:
    """Whether the recording's numerics depend on the CPU by design (filterpy: BLAS)."""
    from flowform_cli.replay import recorded_scenario
    from flowform_protocol.environment import PER_MACHINE, numerics
    from flowform_protocol.recording import read_raw

    raw = read_raw(path)
    return raw.environment.get("numerics", numerics(recorded_scenario(raw))) == PER_MACHINE


def replay(path: Path) -> dict:
    """``flowform replay PATH --check`` (all nodes in process, the CLI's check): its verdict."""
    from flowform_cli.replay import check_file

    try:
        diff, compared, _recording, how = check_file(path)
    except Exception as exc:  # a file that does not replay is reported, the others go on
        return {"path": str(path), "ok": False, "error": f"{type(exc).__name__}: {exc}"}
    # as the CLI: a difference, or nothing compared, is a failure
    return {"path": str(path), "ok": diff is None and compared > 0, "difference": None if diff is None else str(diff),
            "compared": compared, "how": how}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--threads", type=int, help="BLAS threads (threadpoolctl.threadpool_limits)")
    parser.add_argument("--trap", action="store_true", help="arm the LD_PRELOAD BLAS trap first")
    parser.add_argument("--skip-per-machine", action="store_true", help="leave out filterpy recordings")
    args = parser.parse_args(argv)
    if args.trap:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import blas_trap

        blas_trap.arm()

    def say(item: dict) -> None:
        print(json.dumps(item), flush=True)

    limits = contextlib.nullcontext()
    if args.threads is not None:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(args.threads)
    with limits:
        say({"probe": probe()})
        for path in args.files:
            if args.skip_per_machine and per_machine(path):
                say({"path": str(path), "skipped": "per-machine numerics (filterpy estimator: BLAS by design)"})
                continue
            say({"start": str(path)})
            say(replay(path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
