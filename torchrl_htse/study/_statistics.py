"""Statistics over the seeds of a study: percentile-bootstrap intervals and an exact permutation test.

Each seed of a method is one run, so these take one value per seed (a run's final metric) and resample or
relabel the seeds. Everything is seeded: the same values give the same interval and p-value every time.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Sequence

import numpy as np

#: resamples of every bootstrap interval in a comparison's table and curve
BOOTSTRAP_SAMPLES = 2000
#: most splits :func:`permutation_test` lists exactly before it samples that many at random
PERMUTATION_SAMPLES = 20000


def _check_resampling(samples: int, level: float) -> None:
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    if not 0 < level < 1:
        raise ValueError(f"level must lie strictly between 0 and 1, got {level}")


def bootstrap_median_interval(
    values: np.ndarray | Sequence[Sequence[float]],
    *,
    samples: int = BOOTSTRAP_SAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median over seeds (axis 0) and its percentile-bootstrap interval (resampling seeds).

    Args:
        values: ``[seeds, points]`` (a curve per seed), or ``[seeds]``.

    Keyword Args:
        samples: bootstrap resamples.
        level: coverage of the interval.
        seed: seed of the resampling.

    Returns:
        ``(median, low, high)``, each ``[points]`` (scalars for ``[seeds]``).

    Raises:
        ValueError: if ``values`` has no seed, ``samples`` is below 1 or ``level`` is not in (0, 1).

    Examples:
        >>> curves = np.array([[0.0, 1.0], [1.0, 2.0], [2.0, 3.0]])  # 3 seeds, 2 evaluations
        >>> median, low, high = bootstrap_median_interval(curves)
        >>> median.tolist(), bool((low <= median).all() and (median <= high).all())
        ([1.0, 2.0], True)
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 0 or len(values) == 0:
        raise ValueError(f"values must hold at least one seed along axis 0, got shape {values.shape}")
    _check_resampling(samples, level)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(values), size=(samples, len(values)))
    medians = np.median(values[picks], axis=1)  # [samples, points]
    alpha = (1 - level) / 2
    return (
        np.median(values, axis=0),
        np.quantile(medians, alpha, axis=0),
        np.quantile(medians, 1 - alpha, axis=0),
    )


def bootstrap_mean_interval(
    values: Sequence[float], *, samples: int = BOOTSTRAP_SAMPLES, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """A percentile-bootstrap interval of the mean over seeds (resampling seeds).

    Args:
        values: one value per seed.

    Keyword Args:
        samples: bootstrap resamples.
        level: coverage of the interval.
        seed: seed of the resampling.

    Returns:
        ``(low, high)``.

    Raises:
        ValueError: if ``values`` is empty, ``samples`` is below 1 or ``level`` is not in (0, 1).

    Examples:
        >>> low, high = bootstrap_mean_interval([0.5, 0.6, 0.7, 0.4, 0.6])
        >>> 0.4 <= low < 0.56 < high <= 0.7
        True
        >>> bootstrap_mean_interval([2.0])  # one seed: nothing to resample
        (2.0, 2.0)
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or len(x) == 0:
        raise ValueError(f"values must be a non-empty list of one value per seed, got shape {x.shape}")
    _check_resampling(samples, level)
    means = x[np.random.default_rng(seed).integers(0, len(x), size=(samples, len(x)))].mean(axis=1)
    alpha = (1 - level) / 2
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1 - alpha))


def permutation_test(
    a: Sequence[float], b: Sequence[float], *, samples: int = PERMUTATION_SAMPLES, seed: int = 0
) -> float:
    """Two-sided p-value of a difference in means between two methods' seeds (labels exchanged).

    Every split of the pooled runs into groups of ``len(a)`` and ``len(b)`` when there are at most
    ``samples`` of them (252 for 5 seeds each, so p can go down to 2 / 252), else ``samples`` random ones.
    The runs of two methods share seeds but nothing else, so they are treated as independent samples.

    Args:
        a: one method's value per seed.
        b: the other method's value per seed.

    Keyword Args:
        samples: most splits listed exactly; with more, this many random ones.
        seed: seed of the random splits (unused when every split is listed).

    Raises:
        ValueError: if ``a`` or ``b`` is empty, or ``samples`` is below 1.

    Examples:
        >>> permutation_test([1.0, 1.1, 0.9, 1.2, 1.0], [0.0, 0.1, -0.1, 0.2, 0.0]) == 2 / 252
        True
        >>> permutation_test([1.0, 0.0, 1.0], [0.0, 1.0, 1.0])
        1.0
    """
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"a and b need at least one value each, got {len(a)} and {len(b)}")
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    pooled = np.asarray([*a, *b], dtype=np.float64)
    n, k = len(pooled), len(a)
    observed = abs(np.mean(a) - np.mean(b))
    if math.comb(n, k) <= samples:
        splits = np.array([list(c) for c in itertools.combinations(range(n), k)])
    else:
        rng = np.random.default_rng(seed)
        splits = np.argsort(rng.random((samples, n)), axis=1)[:, :k]
    mask = np.zeros((len(splits), n), dtype=bool)
    np.put_along_axis(mask, splits, True, axis=1)
    first = (pooled * mask).sum(1) / k
    second = (pooled * ~mask).sum(1) / (n - k)
    return float(np.mean(np.abs(first - second) >= observed - 1e-12))


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value).

    Raises:
        ValueError: if ``values`` is empty.

    Examples:
        >>> mean_std([1.0, 2.0, 3.0]), mean_std([4.0])
        ((2.0, 1.0), (4.0, 0.0))
    """
    if len(values) == 0:
        raise ValueError("values must hold at least one value")
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0
