"""flowform.fpmath: fdlibm's elementary functions, the same bits everywhere, within fdlibm's
error bounds of the exact value; and the Box-Muller normals built on them."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from flowform import fpmath as fm
from flowform.randomness import make_rng, standard_normal

mpmath.mp.prec = 160

UNARY = {  # name: (exact, ulp bound, samples)
    "sin": (mpmath.sin, 1.0, [(-10.0, 10.0), (-1.6e6, 1.6e6), (-1e-6, 1e-6)]),
    "cos": (mpmath.cos, 1.0, [(-10.0, 10.0), (-1.6e6, 1.6e6), (-1e-6, 1e-6)]),
    "arctan": (mpmath.atan, 1.0, [(-10.0, 10.0), (-1e12, 1e12), (-1e-3, 1e-3)]),
    "exp": (mpmath.exp, 1.0, [(-700.0, 700.0), (-1.0, 1.0), (-1e-9, 1e-9)]),
    "expm1": (mpmath.expm1, 1.0, [(-40.0, 700.0), (-1.0, 1.0), (-1e-9, 1e-9)]),
    "tanh": (mpmath.tanh, 2.02, [(-25.0, 25.0), (-1.0, 1.0), (-1e-9, 1e-9)]),  # fdlibm's (glibc's) bound
    "log": (mpmath.log, 1.0, [(1e-300, 1e-290), (0.5, 2.0), (1.0, 1e300)]),
}


def _ulps(value: float, exact: mpmath.mpf) -> float:
    ref = float(exact)
    return float(abs(mpmath.mpf(value) - exact)) / math.ulp(ref if ref != 0.0 else 5e-324)


@pytest.mark.parametrize("name", sorted(UNARY))
def test_within_fdlibm_error_bounds_of_the_exact_value(name):
    exact, bound, ranges = UNARY[name]
    rng = make_rng(1, f"test-fpmath/{name}")
    worst = 0.0
    for lo, hi in ranges:
        x = rng.uniform(lo, hi, 400)
        got = getattr(fm, name)(x)
        worst = max(worst, max(_ulps(float(g), exact(mpmath.mpf(float(v)))) for g, v in zip(got, x, strict=True)))
    assert worst < bound, f"{name}: {worst:.3f} ulp"


def test_arctan2_within_fdlibm_error_bound_in_every_quadrant():
    rng = make_rng(2, "test-fpmath/atan2")
    y, x = rng.uniform(-5.0, 5.0, 800), rng.uniform(-5.0, 5.0, 800)
    got = fm.arctan2(y, x)
    worst = max(_ulps(float(g), mpmath.atan2(mpmath.mpf(float(a)), mpmath.mpf(float(b))))
                for g, a, b in zip(got, y, x, strict=True))
    assert worst < 1.5  # fdlibm's: pi - atan|y/x| for x < 0 adds a rounding (1.11 ulp seen)


SPECIAL = [0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, 1e-310, -1e-310, 5.0, -5.0]


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


@pytest.mark.parametrize("y", SPECIAL)
def test_arctan2_signed_zeros_and_infinities_as_c99(y):
    for x in SPECIAL:
        if y in (0.0, math.inf, -math.inf) or x in (0.0, math.inf, -math.inf):  # (0.0 == -0.0)
            assert _same(fm.arctan2(y, x), math.atan2(y, x)), (y, x)
    assert math.isnan(fm.arctan2(y, math.nan)) and math.isnan(fm.arctan2(math.nan, y))


def test_special_values():
    inf, nan = math.inf, math.nan
    assert math.isnan(fm.sin(inf)) and math.isnan(fm.cos(-inf)) and math.isnan(fm.sin(nan))
    assert _same(fm.sin(-0.0), -0.0) and fm.cos(0.0) == 1.0
    assert fm.exp(-inf) == 0.0 and fm.exp(inf) == inf and fm.exp(710.0) == inf and fm.exp(-746.0) == 0.0
    assert fm.exp(0.0) == 1.0 and 0.0 < fm.exp(-740.0) < 1e-320  # subnormal, not flushed
    assert fm.expm1(-inf) == -1.0 and _same(fm.expm1(-0.0), -0.0)
    assert fm.tanh(inf) == 1.0 and fm.tanh(-inf) == -1.0 and _same(fm.tanh(-0.0), -0.0)
    assert fm.log(0.0) == -inf and math.isnan(fm.log(-1.0)) and fm.log(inf) == inf and fm.log(1.0) == 0.0
    assert fm.arctan(inf) == math.pi / 2 and fm.arctan(-inf) == -math.pi / 2
    assert fm.hypot(3.0, 4.0) == 5.0


def test_compiled_and_interpreted_forms_give_the_same_bits():
    """The scalar functions are plain Python run by numba; run by CPython (IEEE doubles, no
    fused multiply-add, no reordering) they give the same bits: numba's code contracts and
    reorders nothing, on this CPU or any other."""
    kernels = fm.load()
    rng = make_rng(3, "test-fpmath/forms")
    x = np.concatenate([rng.uniform(-20.0, 20.0, 3000), rng.uniform(-1e5, 1e5, 1000)])
    for name in ("sin", "cos", "arctan", "tanh", "expm1"):
        compiled = getattr(fm, name)(x)
        interpreted = np.array([getattr(kernels, f"scalar_{name}").py_func(v) for v in x.tolist()])
        assert compiled.tobytes() == interpreted.tobytes(), name
    pos = np.abs(x) + 1e-3
    assert fm.log(pos).tobytes() == np.array([kernels.scalar_log.py_func(v) for v in pos.tolist()]).tobytes()
    small = x / 40.0
    assert fm.exp(small).tobytes() == np.array([kernels.scalar_exp.py_func(v) for v in small.tolist()]).tobytes()
    y = rng.uniform(-20.0, 20.0, x.size)
    assert fm.hypot(y, x).tobytes() == np.array(  # numpy's and CPython's own operations, not numba's
        [kernels.scalar_hypot(a, b) for a, b in zip(y.tolist(), x.tolist(), strict=True)]).tobytes()
    assert all(fm.hypot(a, b) == kernels.scalar_hypot(a, b) for a, b in zip(y.tolist(), x.tolist(), strict=True))
    assert fm.arctan2(y, x).tobytes() == np.array(
        [kernels.scalar_arctan2.py_func(a, b) for a, b in zip(y.tolist(), x.tolist(), strict=True)]).tobytes()


def test_arrays_broadcast_and_floats_stay_floats():
    assert type(fm.sin(0.5)) is float and type(fm.arctan2(1.0, 2.0)) is float
    assert type(fm.sin(np.float64(0.5))) is float and type(fm.hypot(3, 4)) is float
    a = np.linspace(-3.0, 3.0, 12).reshape(3, 4)
    assert fm.cos(a).shape == (3, 4)
    assert fm.arctan2(a, 1.0).shape == (3, 4) and fm.hypot(a[:, :1], a).shape == (3, 4)
    assert fm.sin(a[:, ::2]).tobytes() == fm.sin(np.ascontiguousarray(a[:, ::2])).tobytes()
    assert fm.sin(a).tobytes() == np.array([fm.sin(float(v)) for v in a.ravel()]).reshape(3, 4).tobytes()


def test_a_kernel_compiles_fpmath_names_to_the_scalar_forms():
    import numba

    fm.load()

    @numba.njit
    def rotate(theta: float) -> float:
        return fm.cos(theta) * 2.0 + fm.arctan2(theta, 1.0)

    assert rotate(0.3) == fm.cos(0.3) * 2.0 + fm.arctan2(0.3, 1.0)


def test_standard_normal_moments_and_rows():
    rng = make_rng(4, "test-fpmath/normal")
    z = standard_normal(rng, (200_000, 2))
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs(np.mean(z[:, 0] * z[:, 1])) < 0.01  # the pair's two numbers are independent
    assert abs(np.mean(np.abs(z) > 1.96) - 0.05) < 0.003
    # B rows at once = B draws of one row (the world draws noise blocks ahead)
    one, many = make_rng(5, "s"), make_rng(5, "s")
    rows = np.array([standard_normal(one, (2,)) for _ in range(7)])
    assert rows.tobytes() == standard_normal(many, (7, 2)).tobytes()
    with pytest.raises(ValueError, match="even"):
        standard_normal(rng, (3,))
