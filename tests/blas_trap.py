"""An LD_PRELOAD library in which every BLAS / LAPACK entry point of numpy's and scipy's bundled
OpenBLAS ends the process: a child run under it proves that what it ran calls neither.

Each stub writes ``BLAS/LAPACK called: <name>`` to stderr and calls ``_exit(86)``.  One
exception: numpy's import checks its BLAS with a float32 dot of two ones (``_sanity_check``,
``cblas_sdot``), so the ``cblas_sdot`` stubs compute that dot until the process arms the trap
(:func:`arm`, right after ``import numpy``); from then on they end it too.  A library
named in LD_PRELOAD comes first in the global lookup scope, so numpy's and scipy's extension
modules (and the pointers scipy's cython_blas hands to numba) bind to the stubs instead of to
OpenBLAS's functions.

Which symbols: every function the OpenBLAS libraries export under the ``scipy_`` prefix
(scipy-openblas prefixes every BLAS, CBLAS, LAPACK and LAPACKE entry point, so that it clashes
with no other BLAS; numpy's and scipy's modules bind to those names only:
:func:`openblas_imports_of_numpy_and_scipy`), plus the few unprefixed ``cblas_`` ones, except
the library's own housekeeping (thread counts, configuration, core name: what numpy, scipy and
threadpoolctl call at import), :data:`HOUSEKEEPING`.  The unprefixed rest (per-CPU kernels,
the thread server, the memory pool) is OpenBLAS's inside, reached only from those entry points.

The symbols are read from the ELF files themselves (.dynsym), no binutils needed; building the
library needs a C compiler (``cc``, or ``$CC``).

To see where a trapped call comes from, run the child with ``BLAS_TRAP_ABORT=1`` and
``python -X faulthandler``: the stub then aborts instead, and Python prints its stack.
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
import sysconfig
from pathlib import Path

#: The exit code of a process that called a trapped function.
TRAP_EXIT = 86
#: What a stub writes to stderr before the name.
TRAP_MESSAGE = "BLAS/LAPACK called: "
#: The stubs that compute (a float32 dot) until the trap is armed: numpy's import calls them.
BEFORE_ARMED = re.compile(r"^scipy_cblas_sdot(64_)?$")
#: OpenBLAS's own housekeeping, not BLAS / LAPACK: its thread count, configuration, core name
#: and parallel mode (numpy and threadpoolctl read them at import), and the thread callback.
HOUSEKEEPING = re.compile(r"^scipy_(openblas_|goto_)")

_STT_FUNC, _STT_GNU_IFUNC, _SHT_DYNSYM = 2, 10, 11


def _dynamic_symbols(path: Path) -> list[tuple[str, bool, int, int]]:
    """The .dynsym of a 64-bit little-endian ELF file: (name, defined, type, binding) each."""
    with open(path, "rb") as f:
        head = f.read(64)
        if head[:4] != b"\x7fELF" or head[4] != 2 or head[5] != 1:
            raise ValueError(f"{path}: not a 64-bit little-endian ELF file")
        shoff, = struct.unpack_from("<Q", head, 0x28)
        shentsize, shnum = struct.unpack_from("<HH", head, 0x3A)
        f.seek(shoff)
        table = f.read(shentsize * shnum)
        sections = [struct.unpack_from("<IIQQQQIIQQ", table, i * shentsize) for i in range(shnum)]

        def read(section: tuple) -> bytes:
            f.seek(section[4])
            return f.read(section[5])

        out = []
        for section in sections:
            if section[1] != _SHT_DYNSYM:
                continue
            symbols, strings = read(section), read(sections[section[6]])
            for i in range(0, len(symbols) - 23, 24):
                name_at, info, _other, shndx = struct.unpack_from("<IBBH", symbols, i)
                if not name_at:
                    continue
                name = strings[name_at:strings.index(b"\0", name_at)].decode()
                out.append((name, shndx != 0, info & 0xF, info >> 4))
        return out


def exported_functions(path: Path) -> set[str]:
    """The global or weak functions ``path`` defines in its dynamic symbol table."""
    return {name for name, defined, kind, binding in _dynamic_symbols(path)
            if defined and kind in (_STT_FUNC, _STT_GNU_IFUNC) and binding in (1, 2)}


def imported_symbols(path: Path) -> set[str]:
    """The symbols ``path`` needs from other libraries (undefined in its dynamic table)."""
    return {name for name, defined, _kind, _binding in _dynamic_symbols(path) if not defined}


def _site_packages() -> Path:
    return Path(sysconfig.get_paths()["purelib"])


def openblas_libraries() -> list[Path]:
    """numpy's and scipy's bundled OpenBLAS (``numpy.libs/libscipy_openblas64_*.so``,
    ``scipy.libs/libscipy_openblas*.so``, auditwheel's layout); [] if neither is there (a
    numpy built against a system BLAS)."""
    site = _site_packages()
    return sorted({*site.glob("numpy.libs/libscipy_openblas*.so*"), *site.glob("scipy.libs/libscipy_openblas*.so*")})


def trapped_symbols(libraries: list[Path] | None = None) -> list[str]:
    """The BLAS / LAPACK entry points of ``libraries`` (default: :func:`openblas_libraries`)."""
    names: set[str] = set()
    for library in openblas_libraries() if libraries is None else libraries:
        names |= {n for n in exported_functions(library)
                  if n.startswith(("scipy_", "cblas_")) and not HOUSEKEEPING.match(n)}
    return sorted(names)


def openblas_imports_of_numpy_and_scipy(libraries: list[Path] | None = None) -> set[str]:
    """The symbols of the OpenBLAS libraries that numpy's and scipy's extension modules bind to."""
    libraries = openblas_libraries() if libraries is None else libraries
    defined: set[str] = set()
    for library in libraries:
        defined |= exported_functions(library)
    site = _site_packages()
    wanted: set[str] = set()
    for package in ("numpy", "scipy"):
        for module in (site / package).rglob("*.so"):
            wanted |= imported_symbols(module) & defined
    return wanted


def compiler() -> str | None:
    """The C compiler to build the trap with ($CC, gcc, cc), None if there is none."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


def c_source(names: list[str]) -> str:
    """One stub per name: write the message, _exit(TRAP_EXIT) (a :data:`BEFORE_ARMED` one
    only once armed; before, it computes the dot); and ``blas_trap_arm``."""
    lines = ["#include <stdlib.h>", "#include <unistd.h>", "static int armed;",
             "void blas_trap_arm(void) { armed = 1; }", "static const char *const names[] = {"]
    lines += [f'    "{name}",' for name in names]
    lines += [
        "};",
        "static void __attribute__((noreturn, noinline)) trap(int i) {",
        "    const char *n = names[i];",
        "    unsigned long len = 0;",
        "    while (n[len]) len++;",
        f'    static const char head[] = "{TRAP_MESSAGE}";',
        "    (void)!write(2, head, sizeof head - 1);",
        "    (void)!write(2, n, len);",
        '    (void)!write(2, "\\n", 1);',
        '    if (getenv("BLAS_TRAP_ABORT")) abort();  /* python -X faulthandler: where it was called */',
        f"    _exit({TRAP_EXIT});",
        "}",
        "#define STUB(i, name) void name(void) { trap(i); }",
    ]
    for i, name in enumerate(names):
        if BEFORE_ARMED.match(name):
            n = "long long" if name.endswith("64_") else "int"  # the ILP64 library's integers
            lines += [f"float {name}({n} n, const float *x, {n} incx, const float *y, {n} incy) {{",
                      f"    if (armed) trap({i});",
                      "    float s = 0;",
                      f"    for ({n} k = 0; k < n; k++) s += x[k * incx] * y[k * incy];",
                      "    return s;",
                      "}"]
        else:
            lines.append(f"STUB({i}, {name})")
    return "\n".join(lines) + "\n"


def arm() -> None:
    """Arm the trap of this process (loaded by LD_PRELOAD): from now on every stub ends it.
    RuntimeError if the process runs without the trap."""
    import ctypes

    try:
        ctypes.CDLL(None).blas_trap_arm()
    except AttributeError:
        raise RuntimeError("the BLAS trap is not loaded (LD_PRELOAD)") from None


def build(folder: Path, names: list[str] | None = None) -> Path:
    """Compile the trap of ``names`` (default: :func:`trapped_symbols`) into ``folder``: the
    path of the shared library.  RuntimeError if there is no compiler or it fails."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler ($CC, gcc, cc)")
    names = trapped_symbols() if names is None else names
    if not names:
        raise RuntimeError("no BLAS / LAPACK symbols found to trap")
    folder.mkdir(parents=True, exist_ok=True)
    source, library = folder / "blas_trap.c", folder / "libblas_trap.so"
    source.write_text(c_source(names))
    done = subprocess.run([cc, "-O0", "-shared", "-fPIC", "-o", str(library), str(source)],
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{cc} failed: {done.stderr.strip()[-2000:]}")
    return library
