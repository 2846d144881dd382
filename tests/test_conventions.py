"""conventions.wrap: the one definition of an angle's range."""

from __future__ import annotations

import math

import numpy as np

from flowform.conventions import TWO_PI, wrap


def test_wrap_keeps_an_angle_in_range_bit_for_bit_and_moves_others_by_whole_turns():
    rng = np.random.default_rng(3)
    inside = rng.uniform(-math.pi, math.pi, 10_000)
    assert np.array_equal(wrap(inside), inside)  # no rounding of angles that need no wrap
    assert all(wrap(float(a)) == a for a in inside[:200])  # the scalar path is the same
    outside = rng.uniform(-50.0, 50.0, 10_000)
    wrapped = wrap(outside)
    assert np.all(wrapped >= -math.pi - 1e-15) and np.all(wrapped < math.pi)
    turns = (outside - wrapped) / TWO_PI
    assert np.max(np.abs(turns - np.round(turns))) < 1e-12  # whole turns only
    assert np.array_equal(wrapped, [wrap(float(a)) for a in outside])  # array and scalar agree bit for bit
    assert wrap(math.pi) == -math.pi and wrap(-math.pi) == -math.pi and wrap(3 * math.pi) == -math.pi


def test_wrap_of_a_non_finite_angle_is_nan_on_both_paths():
    for bad in (math.inf, -math.inf, math.nan):
        assert math.isnan(wrap(bad))
        with np.errstate(invalid="ignore"):  # inf - inf, as numpy's modulo of inf warned before
            assert np.isnan(wrap(np.array([bad]))).all()
