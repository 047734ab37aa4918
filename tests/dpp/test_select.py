"""select: exactly k distinct candidates, greedy MAP on the explicit kernel, the fill, theta's trade-off,
batches, float32, invariances."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import F64, random_set, sub_log_det
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_htse.dpp import (
    greedy_map,
    quality_diversity_kernel,
    quality_diversity_log_det,
    scale_quality,
    select,
)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_select_returns_exactly_k_distinct_candidates(dtype: torch.dtype) -> None:
    for seed in range(5):
        for n, d, k in ((10, 8, 5), (10, 3, 7), (30, 2, 30), (1, 1, 1)):
            quality, embedding = random_set(n, d, seed=seed, dtype=dtype)
            out = select(quality, embedding, k)
            assert out.index.shape == (k,)
            assert out.index.dtype == torch.long
            assert sorted(set(out.index.tolist())) == sorted(out.index.tolist())
            assert 0 <= out.index.min() and out.index.max() < n
            assert out.num_greedy == min(k, d)


@pytest.mark.parametrize("theta", [0.1, 0.3, 0.5, 0.8])
def test_select_equals_greedy_map_on_the_explicit_kernel(theta: float) -> None:
    # (At theta = 0 every diagonal entry is 1: greedy_map breaks the tie by index, select by quality.)
    for seed in range(8):
        quality, embedding = random_set(20, 10, seed=seed)
        kernel = quality_diversity_kernel(quality, embedding, theta)
        out = select(quality, embedding, 8, theta)
        index, log_det = greedy_map(kernel, 8, return_log_det=True)
        assert out.index.tolist() == index.tolist()
        assert out.num_greedy == 8
        assert out.log_det.item() == pytest.approx(log_det.item(), rel=1e-9, abs=1e-9)
        assert out.log_det.item() == pytest.approx(sub_log_det(kernel, out.index), rel=1e-9, abs=1e-9)


def test_select_fills_by_quality_when_the_rank_runs_out() -> None:
    quality, embedding = random_set(10, 3, seed=0)
    out = select(quality, embedding, 6)
    assert out.num_greedy == 3
    assert out.log_det.item() == float("-inf")
    rest = [i for i in torch.argsort(quality, descending=True).tolist() if i not in out.index[:3].tolist()]
    assert out.index[3:].tolist() == rest[:3]  # the best remaining, best first
    greedy_part = select(quality, embedding, 3)
    assert out.index[:3].tolist() == greedy_part.index.tolist()
    assert math.isfinite(greedy_part.log_det.item())


def test_select_skips_duplicates_until_it_must_fill() -> None:
    base = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=F64)
    embedding = base[[0, 0, 0, 1, 1, 1]]
    quality = torch.tensor([6.0, 5.0, 4.0, 3.0, 2.0, 1.0], dtype=F64)
    out = select(quality, embedding, 4)
    assert out.num_greedy == 2
    assert out.index.tolist() == [0, 3, 1, 2]


def test_zero_embedding_is_only_chosen_by_the_fill() -> None:
    quality, embedding = random_set(6, 3, seed=1)
    embedding[4] = 0.0
    quality[4] = 100.0  # the best quality, but no direction
    out = select(quality, embedding, 3, theta=0.9)
    assert 4 not in out.index.tolist()
    assert torch.isfinite(out.log_det)
    out = select(quality, embedding, 4, theta=0.9)
    assert out.index[-1] == 4 and out.num_greedy == 3


def test_theta_zero_takes_orthogonal_items_over_high_quality_duplicates() -> None:
    k = 4
    duplicates = torch.zeros(k, k + 1, dtype=F64)
    duplicates[:, 0] = 1.0
    orthogonal = torch.eye(k + 1, dtype=F64)[1:]
    embedding = torch.cat([duplicates, orthogonal])  # items 0..3: copies; 4..7: orthogonal
    quality = torch.tensor([10.0] * k + [1.0, 1.2, 0.9, 1.1], dtype=F64)
    out = select(quality, embedding, k, theta=0.0)
    chosen = embedding[out.index]
    torch.testing.assert_close(chosen @ chosen.T, torch.eye(k, dtype=F64))  # mutually orthogonal
    assert sum(i < k for i in out.index.tolist()) <= 1  # at most one of the copies
    assert out.log_det.item() == pytest.approx(0.0, abs=1e-12)  # det(S_D) = 1, the maximum
    # with theta = 0 quality only breaks ties: the first pick is the best of the equally diverse
    assert out.index[0] == 0


def test_theta_zero_breaks_exact_ties_by_quality() -> None:
    out = select(torch.tensor([1.0, 3.0, 2.0]), torch.eye(3), 3, theta=0.0)
    assert out.index.tolist() == [1, 2, 0]  # all equally diverse: best quality first


def test_theta_near_one_takes_the_top_k_by_quality() -> None:
    for seed in range(5):
        quality, embedding = random_set(12, 6, seed=seed)
        out = select(quality, embedding, 5, theta=0.999)
        assert out.index.tolist() == torch.argsort(quality, descending=True)[:5].tolist()
        assert math.isfinite(out.log_det.item())  # no overflow: the quality term stays in log space


def test_theta_controls_the_trade_off_monotonically() -> None:
    quality, embedding = random_set(40, 6, seed=7)
    mean_quality, diversity = [], []
    for theta in (0.0, 0.5, 0.9, 0.99):
        index = select(quality, embedding, 6, theta).index
        mean_quality.append(quality[index].mean().item())
        diversity.append(quality_diversity_log_det(quality, embedding, index, 0.0).item())
    assert mean_quality == sorted(mean_quality)
    assert diversity == sorted(diversity, reverse=True)


def test_select_works_on_raw_returns_of_minus_1e4() -> None:
    quality, embedding = random_set(10, 8, seed=2)
    out = select(quality * 1e3 - 1e4, embedding, 5)
    assert torch.equal(out.index, select(quality, embedding, 5).index)
    assert math.isfinite(out.log_det.item())


def test_select_is_batched() -> None:
    quality, embedding = random_set(24, 3, seed=3)
    quality, embedding = quality.reshape(2, 3, 4), embedding.reshape(2, 3, 4, 3)
    out = select(quality, embedding, 3)
    assert out.index.shape == (2, 3, 3)
    assert out.log_det.shape == out.num_greedy.shape == (2, 3)
    for b in range(2):
        for c in range(3):
            single = select(quality[b, c], embedding[b, c], 3)
            assert out.index[b, c].tolist() == single.index.tolist()
            assert out.log_det[b, c].item() == pytest.approx(single.log_det.item(), rel=1e-9)


def test_select_batch_where_only_some_sets_need_the_fill() -> None:
    quality = torch.tensor([[3.0, 2.0, 1.0], [3.0, 2.0, 1.0]], dtype=F64)
    embedding = torch.stack([torch.eye(3, dtype=F64), torch.ones(3, 3, dtype=F64)])
    out = select(quality, embedding, 3)
    assert out.num_greedy.tolist() == [3, 1]
    assert out.index.tolist() == [[0, 1, 2], [0, 1, 2]]
    assert math.isfinite(out.log_det[0].item()) and out.log_det[1].item() == float("-inf")


def test_select_float32_agrees_with_float64() -> None:
    for seed in range(10):
        quality, embedding = random_set(30, 8, seed=seed)
        out64 = select(quality, embedding, 10)
        out32 = select(quality.float(), embedding.float(), 10)
        assert out32.index.tolist() == out64.index.tolist()
        assert out32.log_det.dtype == torch.float32
        assert out32.log_det.item() == pytest.approx(out64.log_det.item(), rel=1e-4, abs=1e-4)


def test_select_float32_treats_duplicates_as_duplicates() -> None:
    embedding = torch.randn(5, 4).repeat(2, 1)  # each row twice
    out = select(torch.randn(10), embedding, 8)
    assert out.num_greedy == 4


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 20),
    d=st.integers(1, 10),
    theta=st.floats(0.0, 0.95),
    data=st.data(),
)
def test_permuting_the_candidates_permutes_the_selection(
    seed: int, n: int, d: int, theta: float, data: st.DataObject
) -> None:
    k = data.draw(st.integers(1, n))
    quality, embedding = random_set(n, d, seed=seed)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed + 1))
    out = select(quality, embedding, k, theta)
    out_p = select(quality[perm], embedding[perm], k, theta)
    assert perm[out_p.index].tolist() == out.index.tolist()
    assert out_p.num_greedy == out.num_greedy
    assert out_p.log_det.item() == pytest.approx(out.log_det.item(), rel=1e-9, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    shift=st.floats(-1e4, 1e4),
    gain=st.floats(1e-2, 1e3),
    norms=st.floats(1e-3, 1e3),
)
def test_standardised_selection_ignores_reward_units_and_embedding_norms(
    seed: int, shift: float, gain: float, norms: float
) -> None:
    quality, embedding = random_set(12, 4, seed=seed)
    expected = select(quality, embedding, 6).index
    assert torch.equal(select(gain * quality + shift, norms * embedding, 6).index, expected)


def test_huge_qualities_still_count():
    """Returns of 1e20 overflowed the float32 variance, and the quality term vanished from the kernel."""
    quality = torch.tensor([1e20, 2e20, 3e20, 4e20])
    embedding = torch.eye(4)  # equally diverse: quality alone decides
    assert select(quality, embedding, 2, theta=0.9).index.tolist() == [3, 2]
    torch.testing.assert_close(scale_quality(quality), scale_quality(quality.double()).float())
