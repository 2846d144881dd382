"""What the compiled kernels (ukf_kernel.py, control_kernel.py) share: numba's settings and the
scalar forms of the conventions they use.

Settings: machine code cached on disk (a later process loads it in a fraction of a second
instead of compiling for seconds, :func:`cache_dir`), IEEE division (``error_model
"numpy"``: x / 0 is inf or NaN, as in numpy, not ZeroDivisionError) and no fast-math (no
reassociation, no fused multiply-add: each operation rounds as in numpy and in the scalar
reference, so a kernel gives the bits of the code it replaces).

Only the kernel modules import this one (and so numba): they are imported on first use by
the batched classes, so that a process that runs no batch does not pay numba's import.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import tempfile
from pathlib import Path

import numba
import numpy as np

from flowform.conventions import TWO_PI

CORE = Path(__file__).resolve().parent


def cache_dir(core: Path = CORE, fallback: Path | None = None) -> Path:
    """Where numba keeps the kernels' machine code: ``flowform/__pycache__/numba-<digest>``,
    <digest> that of every source file of the package in ``core`` (else the same under
    ``fallback``, by default the temporary directory's ``flowform-numba``, if that folder is
    read-only).

    numba checks a cached kernel against its own module's source only, not against the
    functions it compiled into it from other modules (kinematics.relative_rates_of, this
    module's wrap, constants such as RHO_MIN): a change there would leave a stale kernel.
    Keyed by the whole package, any change to the core compiles the kernels afresh (once, a
    few seconds).  Folders of other digests are removed."""
    digest = hashlib.sha256()
    for path in sorted(core.rglob("*.py")):
        digest.update(path.relative_to(core).as_posix().encode() + b"\0" + path.read_bytes())
    name = f"numba-{digest.hexdigest()[:16]}"
    for parent in (core / "__pycache__", fallback or Path(tempfile.gettempdir()) / "flowform-numba"):
        try:
            parent.mkdir(parents=True, exist_ok=True)
            if not os.access(parent, os.W_OK):
                continue
            for old in parent.glob("numba-*"):
                if old.name != name:
                    shutil.rmtree(old, ignore_errors=True)
            return parent / name
        except OSError:
            continue
    return core / "__pycache__" / name  # neither writable: numba then compiles without caching


numba.config.CACHE_DIR = str(cache_dir())
#: A kernel's helper, compiled into the kernels that call it.
helper = numba.njit(cache=True, error_model="numpy")
#: A kernel called from Python (releases the GIL while it runs).
kernel = numba.njit(cache=True, error_model="numpy", nogil=True)


@helper
def wrap(a: float) -> float:
    """conventions.wrap of one float: a - 2 pi floor((a + pi) / 2 pi), NaN for NaN."""
    return a - TWO_PI * np.floor((a + math.pi) / TWO_PI)


@helper
def minimum(a: float, b: float) -> float:
    """numpy.minimum of two floats: NaN if either is."""
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@helper
def maximum(a: float, b: float) -> float:
    """numpy.maximum of two floats: NaN if either is."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b
