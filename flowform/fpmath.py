"""Elementary functions that give the same bits on every machine: the one place the core's
sin, cos, atan2, exp, log, tanh and hypot come from.

Why our own: the C library's and numpy's versions are not one function but several, picked
by the CPU.  On the same input, numpy's float64 ``arctan2``, ``exp``, ``log``, ``tanh``
(AVX-512 loops) differ in the last bit from its baseline loops, and glibc's ``sin``, ``cos``,
``atan2``, ``exp``, ``log`` differ between its FMA and its SSE2 variants (tried: 10-40 % of
random inputs).  A recording made where one runs would not replay where the other does.

These are the FreeBSD / musl ports of Sun's fdlibm (``k_sin.c``, ``k_cos.c``,
``e_rem_pio2.c``, ``s_atan.c``, ``e_atan2.c``, ``e_exp.c``, ``s_expm1.c``, ``e_log.c``,
``s_tanh.c``): polynomials and exact argument reductions written with + - * / only, and
``frexp`` / ``ldexp`` (exact).  Each IEEE-754 operation is correctly rounded, numba compiles
without fast-math (no reassociation, no fused multiply-add: see compiled.py), and none of
them calls a library, so the result depends on the input alone, on any x86-64 or aarch64
CPU.  Accuracy, tested against 160-bit values (tests/test_fpmath.py): below 1 ulp of the
exact value (0.62-0.81 ulp seen), atan2 below 1.5 (1.11 seen, where pi - atan|y/x| is
formed), tanh below 2.02 (as fdlibm's and glibc's); sin and cos for |x| < 2^20 pi / 2 (about
1.6e6 rad), beyond which they stay deterministic but lose digits (no angle in a run gets
there: limits.py).

``hypot`` is sqrt(x*x + y*y) (one correct rounding each: exact bits everywhere, no scaling:
|x|, |y| <= 1e15 on the wire, so nothing overflows).

Each function takes a float or an array (arrays broadcast, as numpy's do; a float gives a
float), and is a scalar function inside compiled code.  The compiled forms live in
fpmath_kernels.py, loaded on the first call, so that importing the core loads no numba.
"""

from __future__ import annotations

import math
from types import ModuleType

import numpy as np

Real = float | np.ndarray

_kernels: ModuleType | None = None


def load() -> ModuleType:
    """The compiled forms (fpmath_kernels), loaded on the first call; from then on this
    module's names compile to the scalar forms inside numba code too, so that a function
    written once on floats runs both from numpy code and compiled into a kernel
    (kinematics.relative_rates_of).  A kernel module calls it before it defines its kernels."""
    global _kernels
    if _kernels is None:
        from flowform import fpmath_kernels

        _register(fpmath_kernels)
        _kernels = fpmath_kernels
    return _kernels



def warm() -> None:
    """Load (or, on a cold cache, compile) every form the functions take, before a run: a
    float, a contiguous and a strided row, a table, and mixed scalar and array arguments.
    A service calls it before it says it is alive, so that no tick pays for it."""
    k = load()
    row = np.linspace(-1.0, 1.0, 6)
    table = row.reshape(2, 3)
    for name in ("sin", "cos", "arctan", "exp", "expm1", "tanh", "log"):
        f = getattr(k, name)
        f(0.5), f(row), f(table[:, 0]), f(table), f(np.float64(0.5))
    for name in ("arctan2", "hypot"):
        f = getattr(k, name)
        f(0.5, 0.25), f(row, row), f(table[:, 0], table[:, 1]), f(table, table), f(row, 0.5)

def _register(kernels: ModuleType) -> None:
    from numba import types
    from numba.extending import overload

    number = (types.Float, types.Integer)

    def unary(public, scalar):
        @overload(public, jit_options={"cache": True})
        def _compiled(x):
            if isinstance(x, number):
                return lambda x: scalar(x)

    def binary(public, scalar):
        @overload(public, jit_options={"cache": True})
        def _compiled(a, b):
            if isinstance(a, number) and isinstance(b, number):
                return lambda a, b: scalar(a, b)

    for name in ("sin", "cos", "arctan", "exp", "expm1", "tanh", "log"):
        unary(globals()[name], getattr(kernels, f"scalar_{name}"))
    for name in ("arctan2", "hypot"):
        binary(globals()[name], getattr(kernels, f"scalar_{name}"))


def sin(x: Real) -> Real:
    """sin x.  Elementwise on arrays."""
    return (_kernels or load()).sin(x)


def cos(x: Real) -> Real:
    """cos x.  Elementwise on arrays."""
    return (_kernels or load()).cos(x)


def arctan(x: Real) -> Real:
    """atan x, in [-pi/2, pi/2].  Elementwise on arrays."""
    return (_kernels or load()).arctan(x)


def exp(x: Real) -> Real:
    """e^x.  Elementwise on arrays."""
    return (_kernels or load()).exp(x)


def expm1(x: Real) -> Real:
    """e^x - 1, without cancellation near 0.  Elementwise on arrays."""
    return (_kernels or load()).expm1(x)


def tanh(x: Real) -> Real:
    """tanh x (within 2 ulp, as fdlibm's and glibc's).  Elementwise on arrays."""
    return (_kernels or load()).tanh(x)


def log(x: Real) -> Real:
    """Natural logarithm (NaN below 0, -inf at 0).  Elementwise on arrays."""
    return (_kernels or load()).log(x)


def arctan2(y: Real, x: Real) -> Real:
    """atan2(y, x) in [-pi, pi], signed zeros and infinities as C99 says.  Broadcasts."""
    return (_kernels or load()).arctan2(y, x)


def hypot(x: Real, y: Real) -> Real:
    """sqrt(x^2 + y^2): two correctly rounded products, a sum and a sqrt (no scaling).  Broadcasts.

    Two floats take CPython's own operations (the same four give the same bits in CPython
    and compiled code, at a third of a compiled call's cost); arrays the compiled loop (one
    call instead of numpy's four)."""
    if isinstance(x, float) and isinstance(y, float):
        return math.sqrt(x * x + y * y)
    return (_kernels or load()).hypot(x, y)
