"""Bad input to the DPP functions: a ValueError naming the argument and what is allowed."""

from __future__ import annotations

import pytest
import torch
from helpers import random_kernel

from torchrl_htse.dpp import (
    greedy_map,
    quality_diversity_kernel,
    quality_diversity_log_det,
    scale_quality,
    select,
    theta_to_beta,
)


def _psd(n: int = 4) -> torch.Tensor:
    return random_kernel(n, seed=0)


def _nan_row() -> torch.Tensor:
    kernel = _psd()
    kernel[0, 1] = kernel[1, 0] = float("nan")
    return kernel


def _asymmetric() -> torch.Tensor:
    kernel = _psd()
    kernel[0, 3] += 1.0
    return kernel


Q, E, IDX = torch.zeros(4), torch.randn(4, 2), torch.tensor([0, 1])


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    ("fn", "args", "kwargs", "match"),
    [
        (greedy_map, (torch.ones(3, 4), 2), {}, "kernel must be square"),
        (greedy_map, (torch.ones(3), 1), {}, "kernel must have at least 2 dims"),
        (greedy_map, ([[1.0]], 1), {}, "kernel must be a torch.Tensor"),
        (greedy_map, (torch.eye(3, dtype=torch.bool), 1), {}, "kernel must be a real tensor"),
        (greedy_map, (_asymmetric(), 2), {}, "kernel must be symmetric"),
        (greedy_map, (_nan_row(), 4), {}, "kernel must be finite"),
        (greedy_map, (torch.diag(torch.tensor([1.0, INF])), 1), {}, "kernel must be finite"),
        (greedy_map, (torch.diag(torch.tensor([1.0, -1.0])), 1), {}, "positive semidefinite"),
        (greedy_map, (_psd(), 5), {}, r"k must be an integer in \[1, 4\], got 5"),
        (greedy_map, (_psd(), 0), {}, r"k must be an integer in \[1, 4\], got 0"),
        (greedy_map, (_psd(), 2.0), {}, "k must be an integer"),
        (greedy_map, (_psd(), True), {}, "k must be an integer"),
        (greedy_map, (_psd(), 2), {"eps": -1.0}, r"eps must be a finite float in \[0, inf\)"),
        (greedy_map, (_psd(), 2), {"eps": NAN}, "eps must be"),
        (select, (Q, E, 5), {}, r"select: k must be an integer in \[1, 4\]"),
        (select, (Q, E, 0), {}, r"k must be an integer in \[1, 4\]"),
        (select, (Q, E, 2), {"theta": 1.0}, r"theta must be a float in \[0, 1\)"),
        (select, (Q, E, 2), {"theta": -0.1}, r"theta must be a float in \[0, 1\)"),
        (select, (Q, E, 2), {"theta": NAN}, r"theta must be a float in \[0, 1\)"),
        (select, (Q, E, 2), {"eps": -1.0}, "eps must be"),
        (select, (Q, E, 2), {"quality_scale": "rank"}, "select: quality_scale must be one of"),
        (select, (torch.zeros(0), torch.zeros(0, 3), 1), {}, "select: the candidate set is empty"),
        (select, (torch.zeros(3), E, 2), {}, "quality must have shape"),
        (select, (torch.zeros(4, 1), E, 2), {}, "quality must have shape"),
        (select, (Q, torch.randn(4), 2), {}, "embedding must have at least 2 dims"),
        (select, (torch.tensor([0.0, NAN]), torch.randn(2, 2), 1), {}, "quality must be finite"),
        (select, (torch.zeros(2), torch.tensor([[0.0, INF], [1, 0]]), 1), {}, "embedding must be finite"),
        (quality_diversity_kernel, (Q, E), {"theta": 1.5}, "theta must be"),
        (quality_diversity_kernel, (torch.zeros(5), E), {}, "quality must have shape"),
        (quality_diversity_log_det, (Q, E, torch.tensor([0, 4])), {}, r"\[0, 3\]"),
        (quality_diversity_log_det, (Q, E, torch.tensor([0.0])), {}, "index must be an integer tensor"),
        (quality_diversity_log_det, (Q, E, IDX), {"theta": 1.0}, "theta must be"),
        (theta_to_beta, (1.0,), {}, r"theta must be a float in \[0, 1\)"),
        (scale_quality, (torch.zeros(3), "zscore"), {}, "mode must be one of"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(fn, args: tuple, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fn(*args, **kwargs)


def test_symmetry_tolerance_accepts_float32_rounding() -> None:
    embedding = torch.randn(50, 512)
    kernel = embedding @ embedding.T  # not bitwise symmetric in general
    assert greedy_map(kernel, 10, eps=1e-3).shape == (10,)
