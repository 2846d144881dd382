"""The digest of the core's source: what a compiled kernel and a recording's numbers were made by.

One place for it: compiled.py keys numba's cache folder by it (a kernel compiled into from
another module goes stale otherwise), and a recording names it in its ``environment`` record
(protocol/environment.py), so that a replay that differs can say the core's code did.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

CORE = Path(__file__).resolve().parent


def digest(core: Path = CORE) -> str:
    """The first 16 hex digits of the SHA-256 of every ``*.py`` under ``core``: each file's path
    relative to it, a NUL and its bytes, in path order."""
    h = hashlib.sha256()
    for path in sorted(core.rglob("*.py")):
        h.update(path.relative_to(core).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


@functools.cache
def core_digest() -> str:
    """:func:`digest` of the installed core, computed once a process."""
    return digest()
