"""The quality-diversity kernel of Eq. (6)-(8): theta to beta, the kernel, quality scaling, its log det."""

from __future__ import annotations

import pytest
import torch
from helpers import F64, random_set, sub_log_det

from torchrl_htse.dpp import quality_diversity_kernel, quality_diversity_log_det, scale_quality, theta_to_beta


def test_theta_to_beta() -> None:
    assert theta_to_beta(0.0) == 0.0
    assert theta_to_beta(0.5) == 0.5
    assert theta_to_beta(0.9) == pytest.approx(4.5)


def test_kernel_is_diag_exp_beta_r_times_cosine_times_diag_exp_beta_r() -> None:
    quality, embedding = random_set(7, 3, seed=0)
    theta = 0.6
    beta = theta / (2 * (1 - theta))
    r = (quality - quality.mean()) / quality.std(correction=0)
    unit = embedding / embedding.norm(dim=-1, keepdim=True)
    expected = torch.diag(torch.exp(beta * r)) @ (unit @ unit.T) @ torch.diag(torch.exp(beta * r))
    kernel = quality_diversity_kernel(quality, embedding, theta)
    torch.testing.assert_close(kernel, expected)
    assert kernel.dtype == F64
    torch.testing.assert_close(kernel.diagonal(), torch.exp(2 * beta * r))
    assert torch.linalg.eigvalsh(kernel).min() > -1e-12


def test_kernel_at_theta_zero_is_the_cosine_similarity() -> None:
    quality, embedding = random_set(6, 4, seed=1)
    kernel = quality_diversity_kernel(quality, embedding, 0.0)
    expected = torch.nn.functional.cosine_similarity(embedding[:, None], embedding[None, :], dim=-1)
    torch.testing.assert_close(kernel, expected)


def test_kernel_is_batched_and_float32_for_float32_input() -> None:
    quality, embedding = random_set(5, 3, seed=2, dtype=torch.float32)
    batch = quality_diversity_kernel(quality.expand(4, 5), embedding.expand(4, 5, 3))
    assert batch.shape == (4, 5, 5)
    assert batch.dtype == torch.float32
    torch.testing.assert_close(batch[2], quality_diversity_kernel(quality, embedding))


def test_zero_embedding_gives_a_zero_row_not_nan() -> None:
    quality, embedding = random_set(5, 3, seed=3)
    embedding[2] = 0.0
    kernel = quality_diversity_kernel(quality, embedding)
    assert torch.isfinite(kernel).all()
    assert (kernel[2] == 0).all() and (kernel[:, 2] == 0).all()


def test_raw_returns_of_minus_1e4_do_not_underflow() -> None:
    quality = torch.tensor([-1.0e4, -1.2e4, -0.9e4, -1.1e4])
    embedding = torch.eye(4)
    kernel = quality_diversity_kernel(quality, embedding, 0.5)
    assert (kernel.diagonal() > 0.1).all()
    unscaled = quality_diversity_kernel(quality, embedding, 0.5, quality_scale="none")
    assert (unscaled.diagonal() == 0).all()  # why the default scales within the set


@pytest.mark.parametrize(
    ("mode", "expected"),
    [
        ("standardize", [-1.0, -1.0, 1.0, 1.0]),
        ("minmax", [0.0, 0.0, 1.0, 1.0]),
        ("none", [3.0, 3.0, 5.0, 5.0]),
    ],
)
def test_scale_quality_modes(mode: str, expected: list[float]) -> None:
    scaled = scale_quality(torch.tensor([[3.0, 3.0, 5.0, 5.0]]), mode)
    torch.testing.assert_close(scaled, torch.tensor([expected]))


def test_scale_quality_of_equal_qualities_is_zero() -> None:
    for mode in ("standardize", "minmax"):
        assert (scale_quality(torch.full((4,), 7.0), mode) == 0).all()


def test_log_det_split_of_eq_7_and_the_trade_off_of_eq_8() -> None:
    quality, embedding = random_set(9, 5, seed=4)
    index = torch.tensor([0, 3, 4, 8])
    for theta in (0.0, 0.3, 0.7):
        kernel = quality_diversity_kernel(quality, embedding, theta)
        log_det = quality_diversity_log_det(quality, embedding, index, theta)
        assert log_det.item() == pytest.approx(sub_log_det(kernel, index), rel=1e-9)
        # Eq. (8): (1 - theta) log det(L'_D) = theta sum r + (1 - theta) log det(S_D)
        r = scale_quality(quality)[index].sum().item()
        log_det_s = sub_log_det(quality_diversity_kernel(quality, embedding, 0.0), index)
        assert (1 - theta) * log_det.item() == pytest.approx(theta * r + (1 - theta) * log_det_s, rel=1e-9)


def test_log_det_of_a_singular_set_is_minus_inf() -> None:
    embedding = torch.tensor([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]], dtype=F64)
    log_det = quality_diversity_log_det(torch.zeros(3, dtype=F64), embedding, torch.tensor([0, 1]))
    assert log_det.item() == float("-inf")
