"""torchrl_htse.study's statistics over seeds: exact permutation tests and percentile-bootstrap intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchrl_htse.study import (
    bootstrap_mean_interval,
    bootstrap_median_interval,
    mean_std,
    permutation_test,
)


def test_permutation_test_gives_the_exact_p_value_of_small_samples():
    # 2 against 2: 6 splits; only {1, 2} | {3, 4} and its mirror are as far apart as the observed one
    assert permutation_test([1.0, 2.0], [3.0, 4.0]) == pytest.approx(2 / 6)
    # 5 against 5: 252 splits; the observed one is the most extreme, so p = 2 / 252
    assert permutation_test([1.0, 1.1, 0.9, 1.2, 1.0], [0.0, 0.1, -0.1, 0.2, 0.0]) == 2 / 252
    # 1 against 3: 4 splits; the lone value is the largest, its mirror split is itself
    assert permutation_test([10.0], [1.0, 2.0, 3.0]) == pytest.approx(1 / 4)
    assert permutation_test([0.5] * 5, [0.5] * 5) == 1.0, "no difference: every split is as extreme"
    assert permutation_test([1.0, 0.0, 1.0], [0.0, 1.0, 1.0]) == 1.0, "the same values in both"


def test_permutation_test_is_symmetric_and_exact_splits_ignore_the_seed():
    a, b = [0.6, 0.5, 0.7, 0.4, 0.6], [0.5, 0.6, 0.4, 0.6, 0.5]
    p = permutation_test(a, b)
    assert p == permutation_test(b, a) == permutation_test(a, b, seed=7)
    assert 0.3 < p <= 1.0, "no difference to speak of"
    assert math.isclose(p * 252, round(p * 252)), "a count of the 252 splits"


def test_permutation_test_samples_splits_when_there_are_too_many_and_is_seeded():
    a, b = [1.0] * 12, [0.0] * 12  # C(24, 12) = 2,704,156 splits: 20,000 random ones
    assert permutation_test(a, b) < 0.001
    rng = np.random.default_rng(0)
    x, y = rng.normal(0.0, 1.0, 12).tolist(), rng.normal(0.3, 1.0, 12).tolist()
    assert permutation_test(x, y, seed=3) == permutation_test(x, y, seed=3)
    assert len({permutation_test(x, y, samples=500, seed=s) for s in range(5)}) > 1, "random splits"
    exact = permutation_test(x[:5], y[:5])  # 252 splits, listed
    assert permutation_test(x[:5], y[:5], samples=100, seed=0) == pytest.approx(exact, abs=0.15)


def test_bootstrap_mean_interval_holds_the_mean_and_shrinks_with_less_spread():
    wide = bootstrap_mean_interval([0.0, 1.0, 0.2, 0.9, 0.5])
    narrow = bootstrap_mean_interval([0.5, 0.52, 0.48, 0.51, 0.49])
    assert wide[0] < 0.52 < wide[1] and narrow[0] < 0.5 < narrow[1]
    assert narrow[1] - narrow[0] < (wide[1] - wide[0]) / 10
    assert 0.0 <= wide[0] and wide[1] <= 1.0, "the mean of resampled seeds stays within the seeds"


def test_bootstrap_mean_interval_is_seeded_and_wider_at_a_higher_level():
    values = [0.1, 0.4, 0.35, 0.8, 0.6, 0.2]
    assert bootstrap_mean_interval(values) == bootstrap_mean_interval(values, seed=0)
    assert bootstrap_mean_interval(values, seed=1) != bootstrap_mean_interval(values, seed=2)
    low95, high95 = bootstrap_mean_interval(values, level=0.95)
    low50, high50 = bootstrap_mean_interval(values, level=0.5)
    assert low95 < low50 < np.mean(values) < high50 < high95
    assert bootstrap_mean_interval([3.0, 3.0, 3.0]) == (3.0, 3.0), "no spread, no interval"


def test_bootstrap_median_interval_is_per_point_and_holds_the_median():
    curves = np.array([[0.0, 10.0, -5.0], [1.0, 12.0, -4.0], [2.0, 11.0, -6.0], [3.0, 9.0, -5.5]])
    median, low, high = bootstrap_median_interval(curves, seed=4)
    assert median.shape == low.shape == high.shape == (3,)
    np.testing.assert_allclose(median, np.median(curves, axis=0))
    assert (low <= median).all() and (median <= high).all()
    assert (low >= curves.min(0)).all() and (high <= curves.max(0)).all()
    again = bootstrap_median_interval(curves, seed=4)
    assert all(np.array_equal(x, y) for x, y in zip((median, low, high), again))


def test_mean_std_is_the_sample_std_and_zero_for_one_value():
    assert mean_std([1.0, 2.0, 3.0, 4.0]) == pytest.approx((2.5, np.std([1, 2, 3, 4], ddof=1)))
    assert mean_std([7.0]) == (7.0, 0.0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: permutation_test([], [1.0]), "a and b need at least one value"),
        (lambda: permutation_test([1.0], [2.0], samples=0), "samples must be at least 1"),
        (lambda: bootstrap_mean_interval([]), "values must be a non-empty list"),
        (lambda: bootstrap_mean_interval([1.0, 2.0], level=1.0), "level must lie strictly between 0 and 1"),
        (lambda: bootstrap_mean_interval([1.0, 2.0], samples=0), "samples must be at least 1"),
        (lambda: bootstrap_median_interval(np.zeros((0, 3))), "values must hold at least one seed"),
        (lambda: bootstrap_median_interval([[1.0]], level=0.0), "level must lie strictly between 0 and 1"),
        (lambda: mean_std([]), "values must hold at least one value"),
    ],
)
def test_bad_input_is_refused_naming_the_argument(call, message):
    with pytest.raises(ValueError, match=message):
        call()
