"""Fixed-order dense linear algebra (flowform.linalg) against numpy / LAPACK and against the
textbook loops whose bits it promises."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from flowform import linalg
from flowform.fitting import FitError, fit_circle
from flowform.panel import PanelField, circle_nodes
from flowform.randomness import make_rng


def _rng(tag):
    return make_rng(7, f"test-linalg-{tag}")


def _well_conditioned(rng, n):
    return rng.standard_normal((n, n)) + np.sqrt(n) * np.eye(n)


def _graded(rng, n, condition):
    """A random n x n matrix with singular values from 1 down to 1 / condition."""
    q1, _ = np.linalg.qr(rng.standard_normal((n, n)))
    q2, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (q1 * np.geomspace(1.0, 1.0 / condition, n)) @ q2.T


def unblocked_lu(a):
    """The textbook right-looking (k, j, i) LU with partial pivoting, one step at a time in numpy:
    the bits flowform.linalg.lu_factor promises whatever its blocking."""
    a = np.array(a, dtype=float)
    n = len(a)
    piv = np.zeros(n, dtype=np.int64)
    for k in range(n):
        p = k + int(np.argmax(np.abs(a[k:, k])))  # the first largest |a_pk|
        piv[k] = p
        if p != k:
            a[[k, p]] = a[[p, k]]
        a[k + 1 :, k] /= a[k, k]
        a[k + 1 :, k + 1 :] -= np.outer(a[k + 1 :, k], a[k, k + 1 :])  # a product, then a difference
    return a, piv


# -- LU and solves -------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3, 7, 63, 64, 65, 130, 301])
def test_solve_matches_numpy(n):
    rng = _rng(n)
    a = _well_conditioned(rng, n)
    b = rng.standard_normal(n)
    x = linalg.solve(a, b)
    expected = np.linalg.solve(a, b)
    assert x.shape == (n,)
    assert np.max(np.abs(x - expected)) <= 1e-12 * np.max(np.abs(expected))
    assert np.max(np.abs(a @ x - b)) <= 1e-12 * np.max(np.abs(b)) * np.sqrt(n)


def test_factors_reconstruct_the_matrix_with_lapacks_pivots():
    rng = _rng("factors")
    a = rng.standard_normal((90, 90))
    lu, piv = linalg.lu_factor(a)
    lower, upper = np.tril(lu, -1) + np.eye(90), np.triu(lu)
    pa = a.copy()
    for k, p in enumerate(piv):
        pa[[k, p]] = pa[[p, k]]
    np.testing.assert_allclose(lower @ upper, pa, rtol=0, atol=1e-12 * np.abs(a).max())
    assert np.all(np.abs(np.tril(lu, -1)) <= 1.0)  # partial pivoting: |l_ik| <= 1
    assert np.array_equal(piv, scipy.linalg.lu_factor(a)[1])  # dgetrf chose the same rows


def test_pivoting_swaps_rows_and_takes_the_first_largest():
    a = np.array([[0.0, 1.0], [2.0, 3.0]])  # no LU without a swap
    lu, piv = linalg.lu_factor(a)
    assert list(piv) == [1, 1]
    np.testing.assert_array_equal(lu, [[2.0, 3.0], [0.0, 1.0]])
    np.testing.assert_array_equal(linalg.solve(a, [1.0, 5.0]), [1.0, 1.0])
    ties = np.array([[1.0, 2.0, 0.0], [-3.0, 1.0, 1.0], [3.0, 0.0, 4.0]])
    assert linalg.lu_factor(ties)[1][0] == 1  # |-3| = |3|: the first row of them
    perm = np.eye(4)[[2, 0, 3, 1]]
    np.testing.assert_array_equal(linalg.solve(perm, [1.0, 2.0, 3.0, 4.0]), np.linalg.solve(perm, [1, 2, 3, 4]))


@pytest.mark.parametrize("n", [150, 600])
def test_blocked_lu_has_the_bits_of_the_unblocked_loop(n):
    """150: several column blocks and row groups with a remainder; 600: several column tiles of
    the trailing update too."""
    a = _rng(f"bits{n}").standard_normal((n, n))
    lu, piv = linalg.lu_factor(a)
    ref, ref_piv = unblocked_lu(a)
    assert np.array_equal(piv, ref_piv)
    assert lu.tobytes() == ref.tobytes()
    assert linalg.lu_factor(np.asfortranarray(a))[0].tobytes() == lu.tobytes()  # any memory layout


def test_lu_solve_of_columns_has_the_bits_of_each_column_alone():
    rng = _rng("columns")
    a = _well_conditioned(rng, 37)
    factors = linalg.lu_factor(a)
    b = rng.standard_normal((37, 5))
    x = linalg.lu_solve(factors, b)
    assert x.shape == (37, 5)
    for c in range(5):
        assert linalg.lu_solve(factors, b[:, c]).tobytes() == x[:, c].tobytes()
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-12, atol=1e-13)


def test_singular_and_non_finite_matrices_raise():
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        linalg.lu_factor(np.array([[1.0, 2.0], [2.0, 4.0]]))
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        linalg.solve(np.zeros((3, 3)), np.ones(3))
    rank_deficient = np.arange(16.0).reshape(4, 4)  # rows in arithmetic progression: exact zero pivots
    with pytest.raises(np.linalg.LinAlgError):
        linalg.lu_factor(rank_deficient)
    for bad in (np.nan, np.inf):
        a = np.eye(3)
        a[1, 2] = bad
        with pytest.raises(np.linalg.LinAlgError):
            linalg.solve(a, np.ones(3))
    with pytest.raises(np.linalg.LinAlgError):
        linalg.lu_factor(np.ones((2, 3)))
    lu, piv = linalg.lu_factor(np.zeros((0, 0)))
    assert lu.shape == (0, 0) and linalg.lu_solve((lu, piv), np.zeros(0)).shape == (0,)


def test_the_panel_system_solves_as_numpy_does():
    field = PanelField([circle_nodes((0.0, 0.0), 1.0, 150), circle_nodes((3.0, 0.5), 0.7, 150)], (1.0, 0.2))
    rhs = np.random.default_rng(0).standard_normal(field.n_panels)
    expected = np.linalg.solve(field.influence_matrix, rhs)
    assert np.max(np.abs(linalg.solve(field.influence_matrix, rhs) - expected)) <= 1e-12 * np.max(np.abs(expected))


# -- condition number ----------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 5, 40, 256])
def test_condition_1_is_exact_up_to_256(n):
    rng = _rng(f"cond{n}")
    # both inverses are accurate to about kappa 2^-52: 1e-10 relative for a random matrix, 1e-6
    # for one of kappa 1e8
    for a, rel in ((rng.standard_normal((n, n)), 1e-10), (_graded(rng, n, 1e8), 1e-6)):
        assert linalg.condition_1(a) == pytest.approx(np.linalg.cond(a, 1), rel=rel)
        assert linalg.condition_1(a, linalg.lu_factor(a)) == linalg.condition_1(a)


def test_condition_1_exact_meets_numpy_closely_when_well_conditioned():
    a = _well_conditioned(_rng("wc"), 200)
    assert linalg.condition_1(a) == pytest.approx(np.linalg.cond(a, 1), rel=1e-10)


@pytest.mark.parametrize("n", [300, 450, 600])
def test_condition_1_estimate_is_a_close_lower_bound(n):
    """Above EXACT_CONDITION_ORDER, Higham's estimate: a lower bound within a factor 3 of kappa_1
    on random, graded and panel matrices, as good as LAPACK dgecon's (the same algorithm), and
    within 1 % on the panel and random ones."""
    assert n > linalg.EXACT_CONDITION_ORDER
    rng = _rng(f"est{n}")
    half = n // 2
    panels = PanelField([circle_nodes((0.0, 0.0), 1.0, half), circle_nodes((2.5, 0.5), 0.7, n - half)]).influence_matrix
    for a, close in ((rng.standard_normal((n, n)), True), (_graded(rng, n, 1e6), False), (panels, True)):
        exact = np.linalg.cond(a, 1)
        estimate = linalg.condition_1(a)
        assert exact / 3.0 <= estimate <= exact * (1.0 + 1e-9)
        lu, _, _ = scipy.linalg.lapack.dgetrf(a)
        lapack = 1.0 / scipy.linalg.lapack.dgecon(lu, np.abs(a).sum(axis=0).max(), norm="1")[0]
        assert estimate >= 0.99 * lapack
        if close:
            assert estimate >= 0.99 * exact


def test_condition_1_of_special_matrices():
    assert linalg.condition_1(np.zeros((0, 0))) == 1.0
    assert linalg.condition_1(np.eye(7)) == 1.0
    assert linalg.condition_1(np.eye(400)) == 1.0
    assert linalg.condition_1(np.diag([1.0, 1e-6, 4.0])) == pytest.approx(4e6)
    assert linalg.condition_1(np.ones((3, 3))) == np.inf
    assert linalg.condition_1(np.ones((300, 300))) == np.inf
    a = np.eye(3)
    a[0, 0] = np.nan
    assert linalg.condition_1(a) == np.inf


def test_panel_field_condition_number_is_the_1_norm_one():
    small = PanelField([circle_nodes((0.0, 0.0), 1.0, 30), circle_nodes((4.0, 1.0), 1.5, 40)])
    assert small.condition_number == pytest.approx(np.linalg.cond(small.influence_matrix, 1), rel=1e-10)
    large = PanelField([circle_nodes((0.0, 0.0), 1.0, 200), circle_nodes((4.0, 1.0), 1.5, 200)])
    exact = np.linalg.cond(large.influence_matrix, 1)
    assert exact / 3.0 <= large.condition_number <= exact * (1.0 + 1e-9)


# -- products ------------------------------------------------------------------------------------

def test_dot_and_matmul_match_numpy():
    rng = _rng("products")
    x, y = rng.standard_normal(1000), rng.standard_normal(1000)
    assert linalg.dot(x, y) == pytest.approx(x @ y, rel=1e-12)
    assert linalg.dot(x[:3], y[:3]) == (x[0] * y[0] + x[1] * y[1]) + x[2] * y[2]  # in index order
    a, b = rng.standard_normal((7, 50)), rng.standard_normal((50, 3))
    np.testing.assert_allclose(linalg.matmul(a, b), a @ b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(linalg.matvec(a, b[:, 0]), a @ b[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(linalg.matmul(a.T, a), a.T @ a, rtol=1e-12, atol=1e-12)  # a view


# -- least squares and singular values -----------------------------------------------------------

@pytest.mark.parametrize(("m", "k"), [(3, 3), (10, 2), (50, 3), (400, 3)])
def test_lstsq_matches_numpy(m, k):
    rng = _rng(f"lstsq{m}")
    a, b = rng.standard_normal((m, k)), rng.standard_normal(m)
    x = linalg.lstsq(a, b)
    expected = np.linalg.lstsq(a, b, rcond=None)[0]
    assert x.shape == (k,)
    np.testing.assert_allclose(x, expected, rtol=1e-12, atol=1e-12)
    r = linalg.qr_r(a)
    assert np.array_equal(r, np.triu(r))
    np.testing.assert_allclose(r.T @ r, a.T @ a, rtol=1e-12, atol=1e-12)  # R^T R = A^T A


def test_lstsq_refuses_rank_deficient_and_non_finite():
    with pytest.raises(np.linalg.LinAlgError):
        linalg.lstsq(np.column_stack([np.ones(5), np.zeros(5)]), np.ones(5))
    with pytest.raises(np.linalg.LinAlgError):
        linalg.lstsq(np.array([[1.0, np.nan], [0.0, 1.0]]), np.ones(2))


@pytest.mark.parametrize("seed", range(5))
def test_singular_values_match_numpy(seed):
    rng = _rng(f"sv{seed}")
    a = rng.standard_normal((30, 3)) * [1.0, 10.0 ** -seed, 3.0]
    s = linalg.singular_values(a)
    expected = np.linalg.svd(a, compute_uv=False)
    assert np.all(np.diff(s) <= 0.0)
    np.testing.assert_allclose(s, expected, rtol=0, atol=1e-13 * expected[0])
    np.testing.assert_allclose(s, expected, rtol=1e-10)


def _circle_design(points):
    """fitting.py's algebraic-fit design matrix of centred, unit-extent points."""
    q = points - points.mean(axis=0)
    q = q / np.max(np.linalg.norm(q, axis=1))
    return np.column_stack([2.0 * q, np.ones(len(q))])


def test_singular_values_tell_collinear_points():
    rng = _rng("collinear")
    t = np.linspace(-3.0, 12.0, 9)
    lines = [np.column_stack([t, 2.0 + 0.4 * t]), np.column_stack([t, np.zeros(9)]),
             np.column_stack([np.full(9, 5.0), t]), 1e4 + np.outer(rng.uniform(-1, 1, 40), [np.cos(0.7), np.sin(0.7)])]
    for pts in lines:
        s = linalg.singular_values(_circle_design(pts))
        assert s[-1] < 1e-9 * s[0], s
        with pytest.raises(FitError, match="collinear"):
            fit_circle(pts)
    for pts in (np.column_stack([np.cos(t), np.sin(t)]),  # an arc
                np.column_stack([t, 1e-6 * t * t])):  # a bent line: not collinear to 1e-9
        s = linalg.singular_values(_circle_design(pts))
        assert s[-1] > 1e-9 * s[0], s


# -- principal axis ------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(6))
def test_principal_axis_matches_the_svd_up_to_sign(seed):
    rng = _rng(f"axis{seed}")
    angle = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)])
    pts = rng.uniform(-50, 50, 2) + np.outer(rng.uniform(-5, 5, 30), direction) + rng.normal(0.0, 0.3, (30, 2))
    axis = linalg.principal_axis(pts)
    expected = np.linalg.svd(pts - pts.mean(axis=0))[2][0]
    assert np.hypot(*axis) == pytest.approx(1.0, abs=1e-15)
    assert min(np.max(np.abs(axis - expected)), np.max(np.abs(axis + expected))) <= 1e-12
    assert axis @ (pts[-1] - pts[0]) >= 0.0  # from the first point towards the last
    np.testing.assert_allclose(linalg.principal_axis(pts[::-1]), -axis, rtol=0, atol=1e-15)


def test_principal_axis_of_axis_aligned_and_degenerate_points():
    t = np.linspace(0.0, 10.0, 5)
    np.testing.assert_array_equal(linalg.principal_axis(np.column_stack([t, np.zeros(5)])), [1.0, 0.0])
    np.testing.assert_array_equal(linalg.principal_axis(np.column_stack([t[::-1], np.zeros(5)])), [-1.0, 0.0])
    np.testing.assert_array_equal(linalg.principal_axis(np.column_stack([np.ones(5), t])), [0.0, 1.0])
    np.testing.assert_array_equal(linalg.principal_axis(np.ones((4, 2))), [1.0, 0.0])
    diagonal = linalg.principal_axis(np.column_stack([t, -t]))
    np.testing.assert_allclose(diagonal, [np.sqrt(0.5), -np.sqrt(0.5)], rtol=1e-15)
