"""What the compiled kernels (ukf_kernel.py, control_kernel.py) share: numba's settings and the
scalar forms of the conventions they use.

Settings: machine code cached on disk (a later process loads it in a fraction of a second
instead of compiling for seconds, :func:`cache_dir`), IEEE division (``error_model
"numpy"``: x / 0 is inf or NaN, as in numpy, not ZeroDivisionError) and no fast-math (no
reassociation, no fused multiply-add: each operation rounds as written, as it does in numpy
and in the scalar reference).

Only the kernel modules import this one (and so numba): they are imported on first use by
the batched classes, so that a process that runs no batch does not pay numba's import.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

# numba vectorises loops with Intel's SVML math where that library is installed: other bits than
# the C library's sin and cos, which the kernels are tested to share with numpy and the scalar law
os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")

import numba
import numpy as np

from flowform import sources
from flowform.conventions import TWO_PI

CORE = Path(__file__).resolve().parent


def cache_dir(core: Path = CORE, fallback: Path | None = None) -> Path:
    """Where numba keeps the kernels' machine code: ``flowform/__pycache__/numba-<digest>``,
    <digest> that of every source file of the package in ``core``; if that cannot be written,
    the same under ``fallback`` (by default ``flowform-numba-<uid>`` in the temporary
    directory); if neither can, a new private temporary folder (the kernels are then
    compiled afresh by every process, never loaded stale).

    numba checks a cached kernel against its own module's source only, not against the
    functions it compiled into it from other modules (kinematics.relative_rates_of, this
    module's wrap, constants such as RHO_MIN): a change there would leave a stale kernel.
    Keyed by the whole package, any change to the core compiles the kernels afresh (once, a
    few seconds).  Folders of other digests left untouched for an hour are removed (not at
    once: a process of the sources before an edit may still be writing to its own)."""
    name = f"numba-{sources.digest(core)}"
    user = os.getuid() if hasattr(os, "getuid") else "user"
    for parent in (core / "__pycache__", fallback or Path(tempfile.gettempdir()) / f"flowform-numba-{user}"):
        folder = parent / name
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=folder):  # numba needs to write there, not only to see it
                pass
        except OSError:
            continue
        for old in parent.glob("numba-*"):
            with contextlib.suppress(OSError):
                if old.name != name and time.time() - old.stat().st_mtime > 3600:
                    shutil.rmtree(old, ignore_errors=True)
        return folder
    return Path(tempfile.mkdtemp(prefix="flowform-numba-"))


# Set for the process before any kernel is defined (numba reads it as a kernel is decorated);
# a user's NUMBA_CACHE_DIR is overridden, since a cache not keyed by the core could go stale.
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

