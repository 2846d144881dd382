"""The compiled forms of flowform.fpmath (its docstring says what and why): fdlibm's
algorithms as numba functions on floats, and loops over arrays.  fpmath loads this module on
first use (numba's import and start cost most of a second)."""

from __future__ import annotations

import math
import struct

import numba
import numpy as np

from flowform.compiled import helper

# The public forms with their one signature each (a row of any stride: numba's "A" layout
# takes contiguous arrays too), compiled or loaded from the cache when this module is imported,
# so that no run pays for a new form mid-tick.
_scalar1 = numba.njit("float64(float64)", cache=True, error_model="numpy")
_scalar2 = numba.njit("float64(float64, float64)", cache=True, error_model="numpy")
_loop1 = numba.njit("void(float64[:], float64[:])", cache=True, error_model="numpy", nogil=True)
_loop2 = numba.njit("void(float64[:], float64[:], float64[:])", cache=True, error_model="numpy", nogil=True)


def _bits(word: int) -> float:
    """The double whose IEEE-754 bits are ``word``."""
    return struct.unpack("<d", struct.pack("<Q", word))[0]


def _high(word: int) -> float:
    """The smallest double whose high 32 bits are ``word``: fdlibm's tests ``hx < word`` on
    the high word of |x| are ``|x| < _high(word)``."""
    return _bits(word << 32)

# ---------------------------------------------------------------------------------------------
# sin, cos: k_sin.c, k_cos.c, e_rem_pio2.c (the medium-size reduction, three parts of pi/2)

_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10

_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11

_TOINT = 1.5 / 2.220446049250313e-16  # 1.5 * 2^52: adding and subtracting it rounds to an integer
_PIO4 = _bits(0x3FE921FB54442D18)
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of pi/2: n * _PIO2_1 is exact for n < 2^20
_PIO2_1T = 6.07710050650619224932e-11
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
_SIN_SMALL = _high(0x3E500000)  # 2^-26: sin x = x
_COS_SMALL = _high(0x3E46A09E)  # about 2^-27 sqrt 2: cos x = 1
_TRIG_DIRECT = _high(0x3FE921FC)  # |x| <= pi/4 (high word): no reduction


@helper
def _k_sin(x: float, y: float, iy: int) -> float:
    """sin(x + y) on [-pi/4, pi/4], y the tail of x (iy = 0: y is taken as 0)."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    if iy == 0:
        return x + v * (_S1 + z * r)
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


@helper
def _k_cos(x: float, y: float) -> float:
    """cos(x + y) on [-pi/4, pi/4], y the tail of x."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


@helper
def _rem_pio2(x: float) -> tuple[int, float, float]:
    """(n, y0, y1) with x = n pi/2 + y0 + y1, |y0 + y1| <= pi/4 (Cody-Waite in three steps,
    good to 151 bits for |x| < 2^20 pi/2)."""
    fn = x * _INVPIO2 + _TOINT - _TOINT
    n = int(fn)
    r = x - fn * _PIO2_1
    w = fn * _PIO2_1T
    if r - w < -_PIO4:
        n -= 1
        fn -= 1.0
        r = x - fn * _PIO2_1
        w = fn * _PIO2_1T
    elif r - w > _PIO4:
        n += 1
        fn += 1.0
        r = x - fn * _PIO2_1
        w = fn * _PIO2_1T
    y0 = r - w
    ex = math.frexp(x)[1]
    if ex - math.frexp(y0)[1] > 16:  # cancellation: a second step, good to 118 bits
        t = r
        w = fn * _PIO2_2
        r = t - w
        w = fn * _PIO2_2T - ((t - r) - w)
        y0 = r - w
        if ex - math.frexp(y0)[1] > 49:  # a third, good to 151 bits: covers every double
            t = r
            w = fn * _PIO2_3
            r = t - w
            w = fn * _PIO2_3T - ((t - r) - w)
            y0 = r - w
    y1 = (r - y0) - w
    return n, y0, y1


@helper
def scalar_sin(x: float) -> float:
    """sin x (s_sin.c)."""
    ax = abs(x)
    if ax < _TRIG_DIRECT:
        if ax < _SIN_SMALL:
            return x
        return _k_sin(x, 0.0, 0)
    if not math.isfinite(x):
        return x - x  # NaN
    n, y0, y1 = _rem_pio2(x)
    q = n & 3
    if q == 0:
        return _k_sin(y0, y1, 1)
    if q == 1:
        return _k_cos(y0, y1)
    if q == 2:
        return -_k_sin(y0, y1, 1)
    return -_k_cos(y0, y1)


@helper
def scalar_cos(x: float) -> float:
    """cos x (s_cos.c)."""
    ax = abs(x)
    if ax < _TRIG_DIRECT:
        if ax < _COS_SMALL:
            return 1.0
        return _k_cos(x, 0.0)
    if not math.isfinite(x):
        return x - x
    n, y0, y1 = _rem_pio2(x)
    q = n & 3
    if q == 0:
        return _k_cos(y0, y1)
    if q == 1:
        return -_k_sin(y0, y1, 1)
    if q == 2:
        return -_k_cos(y0, y1)
    return _k_sin(y0, y1, 1)


# ---------------------------------------------------------------------------------------------
# atan, atan2: s_atan.c, e_atan2.c

_ATANHI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01,
           1.57079632679489655800e00)
_ATANLO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17,
           6.12323399573676603587e-17)
_AT0, _AT1, _AT2, _AT3 = 3.33333333333329318027e-01, -1.99999999998764832476e-01, \
    1.42857142725034663711e-01, -1.11111104054623557880e-01
_AT4, _AT5, _AT6, _AT7 = 9.09088713343650656196e-02, -7.69187620504482999495e-02, \
    6.66107313738753120669e-02, -5.83357013379057348645e-02
_AT8, _AT9, _AT10 = 4.97687799461593236017e-02, -3.65315727442169155270e-02, 1.62858201153657823623e-02
_PI = 3.1415926535897931160e00
_PI_LO = 1.2246467991473531772e-16
_PIO2 = 1.5707963267948966
_PIO4_ATAN = 0.7853981633974483


@helper
def scalar_arctan(x: float) -> float:
    """atan x (s_atan.c)."""
    if x != x:
        return x
    ax = abs(x)
    if ax >= 7.378697629483821e19:  # 2^66: atan x = +-pi/2
        return _ATANHI[3] if x > 0.0 else -_ATANHI[3]
    if ax < 0.4375:
        if ax < 7.450580596923828e-09:  # 2^-27
            return x
        k = -1
        t = x
    elif ax < 1.1875:
        if ax < 0.6875:
            k = 0
            t = (2.0 * ax - 1.0) / (2.0 + ax)
        else:
            k = 1
            t = (ax - 1.0) / (ax + 1.0)
    elif ax < 2.4375:
        k = 2
        t = (ax - 1.5) / (1.0 + 1.5 * ax)
    else:
        k = 3
        t = -1.0 / ax
    z = t * t
    w = z * z
    s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
    s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
    if k < 0:
        return t - t * (s1 + s2)
    z = _ATANHI[k] - ((t * (s1 + s2) - _ATANLO[k]) - t)
    return -z if x < 0.0 else z


@helper
def scalar_arctan2(y: float, x: float) -> float:
    """atan2(y, x) in [-pi, pi] (e_atan2.c): signed zeros and infinities as C99 says."""
    if x != x or y != y:
        return x + y
    if x == 1.0:
        return scalar_arctan(y)
    m = (1 if math.copysign(1.0, y) < 0.0 else 0) | (2 if math.copysign(1.0, x) < 0.0 else 0)
    if y == 0.0:
        if m <= 1:
            return y  # atan2(+-0, +anything) = +-0
        return _PI if m == 2 else -_PI
    if x == 0.0:
        return -_PIO2 if m & 1 else _PIO2
    if math.isinf(x):
        if math.isinf(y):
            if m == 0:
                return _PIO4_ATAN
            if m == 1:
                return -_PIO4_ATAN
            return 3.0 * _PIO4_ATAN if m == 2 else -3.0 * _PIO4_ATAN
        if m == 0:
            return 0.0
        if m == 1:
            return -0.0
        return _PI if m == 2 else -_PI
    ey = math.frexp(y)[1]
    ex = math.frexp(x)[1]
    if math.isinf(y) or ey - ex > 64:  # |y / x| > 2^64
        return -_PIO2 if m & 1 else _PIO2
    z = 0.0 if m & 2 and ex - ey > 64 else scalar_arctan(abs(y / x))  # 0: |y / x| < 2^-64, x < 0
    if m == 0:
        return z
    if m == 1:
        return -z
    if m == 2:
        return _PI - (z - _PI_LO)
    return (z - _PI_LO) - _PI


# ---------------------------------------------------------------------------------------------
# exp, expm1, tanh: e_exp.c, s_expm1.c, s_tanh.c

_LN2HI = 6.93147180369123816490e-01
_LN2LO = 1.90821492927058770002e-10
_INVLN2 = 1.44269504088896338700e00
_P1 = 1.66666666666666019037e-01
_P2 = -2.77777777770155933842e-03
_P3 = 6.61375632143793436117e-05
_P4 = -1.65339022054652515390e-06
_P5 = 4.13813679705723846039e-08
_EXP_BIG = _high(0x4086232B)  # about 708.4
_EXP_OVER = 7.09782712893383973096e02
_EXP_UNDER = -7.45133219101941108420e02
_HALF_LN2 = _high(0x3FD62E43)  # |x| > 0.5 ln 2 (hx > 0x3fd62e42)
_THREEHALF_LN2 = _high(0x3FF0A2B2)  # |x| >= 1.5 ln 2
_EXP_TINY = _high(0x3E300001)  # |x| > 2^-28 (hx > 0x3e300000)


@helper
def scalar_exp(x: float) -> float:
    """e^x (e_exp.c): x = k ln2 + r, exp r by a rational approximation, times 2^k."""
    if x != x:
        return x
    ax = abs(x)
    if ax >= _EXP_BIG:
        if x > _EXP_OVER:
            return math.inf
        if x < _EXP_UNDER:
            return 0.0
    if ax >= _HALF_LN2:
        k = int(_INVLN2 * x + (0.5 if x >= 0.0 else -0.5)) if ax >= _THREEHALF_LN2 else (1 if x >= 0.0 else -1)
        hi = x - k * _LN2HI  # exact: k * _LN2HI has few bits
        lo = k * _LN2LO
        r = hi - lo
    elif ax >= _EXP_TINY:
        k = 0
        hi = x
        lo = 0.0
        r = x
    else:
        return 1.0 + x
    rr = r * r
    c = r - rr * (_P1 + rr * (_P2 + rr * (_P3 + rr * (_P4 + rr * _P5))))
    y = 1.0 + (r * c / (2.0 - c) - lo + hi)
    if k == 0:
        return y
    if k < -1021:  # 2^k is subnormal: scale in two exact steps
        return math.ldexp(y, k + 1000) * 9.332636185032189e-302  # 2^-1000
    return math.ldexp(y, k)


_Q1 = -3.33333333333331316428e-02
_Q2 = 1.58730158725481460165e-03
_Q3 = -7.93650757867487942473e-05
_Q4 = 4.00821782732936239552e-06
_Q5 = -2.01099218183624371326e-07
_EXPM1_TINY = _high(0x3C900000)  # 2^-54
_EXPM1_BIG = _high(0x4043687A)  # 56 ln 2


@helper
def scalar_expm1(x: float) -> float:
    """e^x - 1 without cancellation near 0 (s_expm1.c)."""
    if x != x:
        return x
    ax = abs(x)
    if ax >= _EXPM1_BIG:  # |x| >= 56 ln 2: e^x - 1 is e^x or -1 to double precision
        if x < 0.0:
            return -1.0
        if x > _EXP_OVER:
            return math.inf
    if ax >= _HALF_LN2:
        if ax < _THREEHALF_LN2:
            if x > 0.0:
                hi = x - _LN2HI
                lo = _LN2LO
                k = 1
            else:
                hi = x + _LN2HI
                lo = -_LN2LO
                k = -1
        else:
            k = int(_INVLN2 * x + (0.5 if x >= 0.0 else -0.5))
            t = float(k)
            hi = x - t * _LN2HI
            lo = t * _LN2LO
        x = hi - lo
        c = (hi - x) - lo
    elif ax < _EXPM1_TINY:
        return x
    else:
        k = 0
        c = 0.0
    hfx = 0.5 * x
    hxs = x * hfx
    r1 = 1.0 + hxs * (_Q1 + hxs * (_Q2 + hxs * (_Q3 + hxs * (_Q4 + hxs * _Q5))))
    t = 3.0 - r1 * hfx
    e = hxs * ((r1 - t) / (6.0 - x * t))
    if k == 0:
        return x - (x * e - hxs)
    e = x * (e - c) - c
    e -= hxs
    if k == -1:
        return 0.5 * (x - e) - 0.5
    if k == 1:
        if x < -0.25:
            return -2.0 * (e - (x + 0.5))
        return 1.0 + 2.0 * (x - e)
    if k <= -2 or k > 56:
        y = 1.0 - (e - x)
        return math.ldexp(y, k) - 1.0
    if k < 20:
        t = 1.0 - math.ldexp(1.0, -k)  # 1 - 2^-k
        y = t - (e - x)
        return math.ldexp(y, k)
    t = math.ldexp(1.0, -k)
    y = x - (e + t)
    y += 1.0
    return math.ldexp(y, k)


_TANH_TINY = _high(0x3C800000)  # 2^-55: tanh x = x


@helper
def scalar_tanh(x: float) -> float:
    """tanh x (s_tanh.c, by expm1)."""
    if x != x:
        return x
    ax = abs(x)
    if ax >= 22.0:
        return math.copysign(1.0, x)
    if ax < _TANH_TINY:
        return x * (1.0 + x)
    if ax >= 1.0:
        t = scalar_expm1(2.0 * ax)
        z = 1.0 - 2.0 / (t + 2.0)
    else:
        t = scalar_expm1(-2.0 * ax)
        z = -t / (t + 2.0)
    return -z if x < 0.0 else z


# ---------------------------------------------------------------------------------------------
# log: e_log.c

_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_SQRT2_HALF = _high(0x3FE6A09E)


@helper
def scalar_log(x: float) -> float:
    """Natural log (e_log.c): x = 2^k (1 + f), sqrt(2)/2 <= 1 + f < sqrt(2), log(1 + f) by
    s = f / (2 + f) and a polynomial in s^2."""
    if x != x or x == math.inf:
        return x
    if x == 0.0:
        return -math.inf
    if x < 0.0:
        return math.nan
    m, k = math.frexp(x)  # x = m 2^k, 0.5 <= m < 1 (exact, subnormals too)
    if m < _SQRT2_HALF:
        m *= 2.0  # exact
        k -= 1
    f = m - 1.0  # exact (Sterbenz)
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    r = t2 + t1
    dk = float(k)
    return s * (hfsq + r) + dk * _LN2LO - hfsq + f + dk * _LN2HI


@helper
def scalar_hypot(x: float, y: float) -> float:
    """sqrt(x^2 + y^2), two correctly rounded operations and a correctly rounded sqrt."""
    return math.sqrt(x * x + y * y)


# ---------------------------------------------------------------------------------------------
# The entry points from Python: four compiled functions with one signature each (a row of any
# stride: numba's "A" layout takes contiguous rows too), the function chosen by its code.  Four,
# not one per function and form: loading a compiled function from numba's cache costs about
# 50 ms, and these are loaded when this module is imported, so that no tick pays for it.

UNARY = ("sin", "cos", "arctan", "exp", "expm1", "tanh", "log")
BINARY = ("arctan2", "hypot")
_options = dict(cache=True, error_model="numpy", nogil=True)


@numba.njit("float64(int64, float64)", **_options)
def _unary_scalar(code: int, x: float) -> float:
    if code == 0:
        return scalar_sin(x)
    if code == 1:
        return scalar_cos(x)
    if code == 2:
        return scalar_arctan(x)
    if code == 3:
        return scalar_exp(x)
    if code == 4:
        return scalar_expm1(x)
    if code == 5:
        return scalar_tanh(x)
    return scalar_log(x)


@numba.njit("float64(int64, float64, float64)", **_options)
def _binary_scalar(code: int, a: float, b: float) -> float:
    if code == 0:
        return scalar_arctan2(a, b)
    return scalar_hypot(a, b)


@numba.njit("void(int64, float64[:], float64[:])", **_options)
def _unary_loop(code: int, x: np.ndarray, out: np.ndarray) -> None:
    if code == 0:
        for i in range(x.size):
            out[i] = scalar_sin(x[i])
        return
    if code == 1:
        for i in range(x.size):
            out[i] = scalar_cos(x[i])
        return
    if code == 2:
        for i in range(x.size):
            out[i] = scalar_arctan(x[i])
        return
    if code == 3:
        for i in range(x.size):
            out[i] = scalar_exp(x[i])
        return
    if code == 4:
        for i in range(x.size):
            out[i] = scalar_expm1(x[i])
        return
    if code == 5:
        for i in range(x.size):
            out[i] = scalar_tanh(x[i])
        return
    for i in range(x.size):
        out[i] = scalar_log(x[i])


@numba.njit("void(int64, float64[:], float64[:], float64[:])", **_options)
def _binary_loop(code: int, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    if code == 0:
        for i in range(a.size):
            out[i] = scalar_arctan2(a[i], b[i])
    else:
        for i in range(a.size):
            out[i] = scalar_hypot(a[i], b[i])


Real = float | np.ndarray


def _unary(name: str):
    code = UNARY.index(name)

    def apply(x: Real) -> Real:
        if isinstance(x, float):  # scalar code's hot path (numpy's float64 too): no array made
            return _unary_scalar(code, x)
        if type(x) is np.ndarray and x.dtype == np.float64:
            if x.ndim == 1:  # a strided row or column as it is: no copy
                out = np.empty(x.shape[0])
                _unary_loop(code, x, out)
                return out
            if x.ndim and x.flags.c_contiguous:
                out = np.empty(x.shape)
                _unary_loop(code, x.reshape(-1), out.reshape(-1))
                return out
        a = np.asarray(x, dtype=np.float64)
        out = np.empty(a.shape)
        _unary_loop(code, np.ascontiguousarray(a).reshape(-1), out.reshape(-1))
        return float(out) if out.ndim == 0 else out
    apply.__name__ = name
    apply.__doc__ = f"{globals()['scalar_' + name].__doc__}  Elementwise on arrays (a float for a 0-d input)."
    return apply


def _binary(name: str):
    code = BINARY.index(name)

    def apply(a: Real, b: Real) -> Real:
        if isinstance(a, float) and isinstance(b, float):
            return _binary_scalar(code, a, b)
        if (type(a) is np.ndarray and type(b) is np.ndarray and a.shape == b.shape
                and a.dtype == np.float64 and b.dtype == np.float64):
            if a.ndim == 1:  # the common case: two columns of one table, strided as they are
                out = np.empty(a.shape[0])
                _binary_loop(code, a, b, out)
                return out
            if a.ndim and a.flags.c_contiguous and b.flags.c_contiguous:
                out = np.empty(a.shape)
                _binary_loop(code, a.reshape(-1), b.reshape(-1), out.reshape(-1))
                return out
        x, y = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
        out = np.empty(x.shape)
        _binary_loop(code, np.ascontiguousarray(x).reshape(-1), np.ascontiguousarray(y).reshape(-1), out.reshape(-1))
        return float(out) if out.ndim == 0 else out
    apply.__name__ = name
    apply.__doc__ = f"{globals()['scalar_' + name].__doc__}  Elementwise on broadcast arrays (a float for 0-d inputs)."
    return apply


sin = _unary("sin")
cos = _unary("cos")
arctan = _unary("arctan")
exp = _unary("exp")
expm1 = _unary("expm1")
tanh = _unary("tanh")
log = _unary("log")
arctan2 = _binary("arctan2")
hypot = _binary("hypot")
