"""greedy_map: pick for pick the brute-force greedy, never above the exact MAP, its fast paths and
checks, invariances, and CUDA where present."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from helpers import F64, random_kernel, random_set, sub_log_det
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_htse.dpp import greedy_map, select
from torchrl_htse.dpp._reference import exact_map, naive_greedy_map


@pytest.mark.parametrize(
    ("n", "rank"),
    [(1, 1), (2, 2), (3, 1), (5, 5), (8, 3), (12, 12), (20, 6), (30, 30), (40, 9)],
)
def test_greedy_map_equals_naive_greedy(n: int, rank: int) -> None:
    for seed in range(8):
        kernel = random_kernel(n, rank, seed=seed)
        for k in {1, max(1, n // 2), n}:
            expected, expected_log_det = naive_greedy_map(kernel, k)
            index, log_det = greedy_map(kernel, k, return_log_det=True)
            assert index.tolist() == expected, (n, rank, seed, k)
            assert log_det.item() == pytest.approx(expected_log_det, rel=1e-8, abs=1e-8)


def test_greedy_map_float32_equals_naive_greedy_on_well_conditioned_kernels() -> None:
    for seed in range(10):
        kernel = random_kernel(25, seed=seed, dtype=torch.float32)
        index, log_det = greedy_map(kernel, 8, return_log_det=True)
        assert index.dtype == torch.long
        assert log_det.dtype == torch.float32
        assert index.tolist() == naive_greedy_map(kernel.double(), 8)[0]
        assert log_det.item() == pytest.approx(sub_log_det(kernel.double(), index), rel=1e-4)


def test_log_det_is_the_log_det_of_the_picked_submatrix() -> None:
    kernel = random_kernel(30, seed=3)
    index, log_det = greedy_map(kernel, 12, return_log_det=True)
    assert log_det.item() == pytest.approx(sub_log_det(kernel, index), rel=1e-10)


def test_first_pick_is_the_largest_diagonal_entry_and_ties_go_to_the_lowest_index() -> None:
    kernel = torch.diag(torch.tensor([1.0, 4.0, 2.0, 4.0], dtype=F64))
    assert greedy_map(kernel, 4).tolist() == [1, 3, 2, 0]


def test_rank_deficient_kernel_stops_at_its_rank() -> None:
    for rank in (1, 3, 7):
        kernel = random_kernel(15, rank, seed=rank)
        index, log_det = greedy_map(kernel, 10, return_log_det=True)
        assert index.shape == (rank,)
        assert len(set(index.tolist())) == rank
        assert math.isfinite(log_det.item())


def test_picks_are_distinct_even_when_rounding_noise_is_all_that_is_left() -> None:
    # float32, eps=0: after the rank is used up every gain is rounding noise, a picked item's too.
    for seed in range(10):
        kernel = 1e4 * random_kernel(12, 2, seed=seed, dtype=torch.float32)
        index = greedy_map(kernel, 12, eps=0.0)
        assert len(set(index.tolist())) == index.numel()


def test_eps_stops_when_the_best_gain_is_not_above_it() -> None:
    kernel = random_kernel(12, seed=5)
    full, _ = naive_greedy_map(kernel, 12)
    gains = [math.exp(naive_greedy_map(kernel, t + 1)[1] - naive_greedy_map(kernel, t)[1]) for t in range(12)]
    eps = (gains[5] + gains[6]) / 2  # greedy gains decrease: the 7th is the first below eps
    assert gains[6] < eps < gains[5]
    assert greedy_map(kernel, 12, eps=eps).tolist() == full[:6]


def test_zero_kernel_gives_no_picks() -> None:
    assert greedy_map(torch.zeros(4, 4), 2).shape == (0,)
    _, log_det = greedy_map(torch.zeros(4, 4), 2, return_log_det=True)
    assert log_det.item() == 0.0


def test_batched_kernels_equal_one_by_one_and_pad_with_minus_one() -> None:
    kernels = torch.stack([random_kernel(10, rank, seed=rank) for rank in (10, 2, 6, 10, 1, 4)]).reshape(
        2, 3, 10, 10
    )
    index, log_det = greedy_map(kernels, 7, return_log_det=True)
    assert index.shape == (2, 3, 7)
    assert log_det.shape == (2, 3)
    for b in range(2):
        for c in range(3):
            single, single_log_det = greedy_map(kernels[b, c], 7, return_log_det=True)
            m = single.numel()
            assert index[b, c, :m].tolist() == single.tolist()
            assert (index[b, c, m:] == -1).all()
            assert log_det[b, c].item() == pytest.approx(single_log_det.item(), rel=1e-10)
    assert (index >= 0).sum(-1).tolist() == [[7, 2, 6], [7, 1, 4]]


def test_batch_pads_to_the_largest_count_not_to_k() -> None:
    kernels = torch.stack([random_kernel(8, 2, seed=0), random_kernel(8, 3, seed=1)])
    assert greedy_map(kernels, 6).shape == (2, 3)


def test_empty_batch() -> None:
    assert greedy_map(torch.zeros(0, 5, 5), 3).shape == (0, 0)


def test_integer_kernel_is_computed_in_float32() -> None:
    index, log_det = greedy_map(torch.eye(3, dtype=torch.long) * 2, 2, return_log_det=True)
    assert index.tolist() == [0, 1]
    assert log_det.dtype == torch.float32
    assert log_det.item() == pytest.approx(2 * math.log(2))


def test_greedy_map_does_not_modify_its_input_or_track_gradients() -> None:
    kernel = random_kernel(6, seed=0).requires_grad_()
    before = kernel.detach().clone()
    _, log_det = greedy_map(kernel, 3, return_log_det=True)
    assert torch.equal(kernel.detach(), before)
    assert not log_det.requires_grad


def _batched_greedy(kernel: torch.Tensor, k: int, eps: float) -> tuple[list[int], torch.Tensor]:
    """The batched loop (``greedy_core``) on one kernel: what ``greedy_map`` ran before its 1-D path."""
    from torchrl_htse.dpp._greedy import greedy_core

    batch = kernel.unsqueeze(0)
    arange = torch.arange(1)
    picks, gains = greedy_core(torch.diagonal(batch, dim1=-2, dim2=-1), lambda j: batch[arange, j], k, eps)
    return picks[0].tolist(), gains[0]


def _numpy_loop(kernel: torch.Tensor, k: int, eps: float) -> tuple[list[int], torch.Tensor]:
    """The NumPy loop of the one-kernel CPU path, padded as the batched loop pads: ``-1`` and gain 1."""
    from torchrl_htse.dpp._greedy import greedy_numpy

    picks, gains = greedy_numpy(kernel.numpy(), k, eps)
    pad = k - len(picks)
    return picks + [-1] * pad, torch.tensor(gains + [1.0] * pad, dtype=kernel.dtype)


def _tie_kernel(dtype: torch.dtype) -> torch.Tensor:
    """Duplicated items and equal diagonal entries: exact ties at every step."""
    base = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [0.0, 1.0, 0.0]], dtype=dtype)
    embedding = base[[3, 0, 1, 0, 2, 3, 1, 2]]
    return embedding @ embedding.T


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_single_kernel_path_equals_the_batched_loop_and_the_reference(dtype: torch.dtype) -> None:
    cases = [
        (random_kernel(n, rank, seed=seed, dtype=dtype), k)
        for seed in range(6)
        for n, rank, k in ((1, 1, 1), (7, 7, 7), (30, 30, 12), (40, 6, 20), (60, 60, 60))
    ]
    cases += [(_tie_kernel(dtype), k) for k in (1, 3, 8)]  # ties, then early stop at rank 3
    cases += [(torch.eye(5, dtype=dtype), 5), (torch.zeros(4, 4, dtype=dtype), 3)]
    for kernel, k in cases:
        eps = 1e-10 if dtype == F64 else 1e-5 * kernel.diagonal().max().item()
        expected, expected_gains = _batched_greedy(kernel, k, eps)
        picks, gains = _numpy_loop(kernel, k, eps)
        assert picks == expected
        torch.testing.assert_close(gains, expected_gains)  # the dot products may round differently
        index, log_det = greedy_map(kernel, k, eps, return_log_det=True)
        m = sum(i >= 0 for i in expected)
        assert index.tolist() == expected[:m]
        assert log_det.item() == pytest.approx(expected_gains.log().sum().item(), rel=1e-4, abs=1e-4)
        if dtype == F64 or kernel.shape[0] <= 30:  # float32 on ill-conditioned kernels: rounding decides
            assert index.tolist() == naive_greedy_map(kernel.double(), k, eps)[0]
    assert greedy_map(_tie_kernel(dtype), 8).tolist() == [4, 0, 1]  # ties go to the lowest index


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_single_kernel_path_on_a_larger_kernel_equals_the_batched_loop(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(0)
    factor = torch.randn(300, 40, generator=g, dtype=F64)
    kernel = (factor @ factor.T / 40).to(dtype)  # rank 40 < k: stops early
    eps = 1e-10 if dtype == F64 else 1e-4
    expected, expected_gains = _batched_greedy(kernel, 60, eps)
    picks, gains = _numpy_loop(kernel, 60, eps)
    assert 0 < sum(i >= 0 for i in expected) < 60
    assert picks == expected
    torch.testing.assert_close(gains, expected_gains)


def test_single_kernel_path_accepts_non_contiguous_kernels_and_stops_on_nan() -> None:
    kernel = random_kernel(20, seed=1)
    transposed = kernel.T  # a view, not contiguous
    assert greedy_map(transposed, 10).tolist() == _batched_greedy(kernel.T.contiguous(), 10, 1e-10)[0]
    bad = kernel.clone()
    bad[3, :] = bad[:, 3] = float("nan")
    bad[3, 3] = 1.0
    with pytest.raises(ValueError, match="kernel must be finite"):
        greedy_map(bad, 20)


def _numpy_greedy(kernel: np.ndarray, k: int, eps: float) -> list[int]:
    """The textbook NumPy greedy of ``benchmarks/dpp_speed.py``: the fast path must pick as it does."""
    n = kernel.shape[0]
    d2, c, picks = np.diag(kernel).copy(), np.zeros((k, n), dtype=kernel.dtype), []
    for t in range(k):
        j = int(np.argmax(d2))
        if not d2[j] > eps:
            break
        picks.append(j)
        e = (kernel[j] - c[:t, j] @ c[:t]) / np.sqrt(d2[j])
        c[t] = e
        d2 -= e * e
        d2[j] = -np.inf
    return picks


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_numpy_fast_path_equals_the_batched_path_and_the_numpy_greedy(dtype: torch.dtype) -> None:
    """One CPU kernel runs in NumPy; a batch of two copies of it runs the torch loop: same picks."""
    for seed, (n, rank, k) in enumerate([(50, 50, 25), (200, 200, 80), (300, 30, 60), (600, 12, 40)]):
        kernel = random_kernel(n, rank, seed=seed, dtype=dtype)
        if dtype == torch.float32:  # a well-conditioned float32 kernel: rounding does not decide
            g = torch.Generator().manual_seed(seed)
            factor = torch.randn(n, rank, generator=g, dtype=F64)
            kernel = (factor @ factor.T / rank).to(dtype)
        eps = 1e-10 if dtype == F64 else 1e-4
        index, log_det = greedy_map(kernel, k, eps, return_log_det=True)
        batch_index, batch_log_det = greedy_map(torch.stack([kernel, kernel]), k, eps, return_log_det=True)
        assert index.tolist() == batch_index[0].tolist() == batch_index[1].tolist()
        if rank < k:  # eps stopped the search at the rank
            assert index.numel() == rank
        assert index.tolist() == _numpy_greedy(kernel.numpy(), k, eps)
        tol = 1e-9 if dtype == F64 else 1e-3
        assert log_det.item() == pytest.approx(batch_log_det[0].item(), rel=tol, abs=tol)
        assert log_det.item() == pytest.approx(sub_log_det(kernel.double(), index), rel=tol, abs=tol)


def test_numpy_fast_path_reads_views_without_copying_or_writing_them() -> None:
    kernel = random_kernel(30, seed=2)
    expected = greedy_map(kernel, 10).tolist()
    leaf = kernel.clone().requires_grad_(True)
    assert greedy_map(leaf, 10).tolist() == expected
    assert leaf.grad is None and torch.equal(leaf.detach(), kernel)
    assert greedy_map(torch._neg_view(-kernel), 10).tolist() == expected  # a view with the negative bit


@pytest.mark.parametrize("row", [3, 40, 599])  # the first block of rows checked, a later one, the last
def test_numpy_fast_path_checks_every_block_of_the_picked_columns(row: int) -> None:
    g = torch.Generator().manual_seed(0)
    factor = torch.randn(600, 600, generator=g, dtype=F64)
    kernel = factor @ factor.T / 600
    picks = greedy_map(kernel, 20).tolist()
    column = next(j for j in picks if j != row)
    asymmetric = kernel.clone()
    asymmetric[row, column] += 1.0
    with pytest.raises(ValueError, match="kernel must be symmetric"):
        greedy_map(asymmetric, 20)
    with pytest.raises(ValueError, match="kernel must be symmetric"):
        greedy_map(torch.stack([asymmetric, kernel]), 20)  # the batched check says the same
    # an inf in a later row of the picked columns wins over the asymmetry, as in the batched check
    asymmetric[599 if row != 599 else 598, column] = float("inf")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy's invalid-value warnings stay inside the check
        with pytest.raises(ValueError, match="kernel must be finite"):
            greedy_map(asymmetric, 20)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize(("n", "rank", "k"), [(1, 1, 1), (12, 4, 12), (100, 100, 5), (300, 40, 60)])
def test_check_false_gives_the_same_picks_and_log_det(dtype: torch.dtype, n: int, rank: int, k: int) -> None:
    """One kernel (NumPy path, one block of the check and several) and a batch (torch loop)."""
    eps = 1e-10 if dtype == F64 else 1e-4
    for seed in range(3):
        kernel = random_kernel(n, rank, seed=seed, dtype=dtype)
        for kernels in (kernel, torch.stack([kernel, kernel.flip(0, 1)])):
            checked = greedy_map(kernels, k, eps, return_log_det=True)
            unchecked = greedy_map(kernels, k, eps, return_log_det=True, check=False)
            assert torch.equal(unchecked[0], checked[0])
            assert torch.equal(unchecked[1], checked[1])
            assert torch.equal(greedy_map(kernels, k, eps, check=False), checked[0])


def test_check_false_skips_the_kernel_checks() -> None:
    kernel = random_kernel(6, seed=0)
    asymmetric = kernel.clone()
    asymmetric[0, 3] += 1.0
    negative = torch.diag(torch.tensor([1.0, -1.0, 2.0]))
    for bad in (asymmetric, negative, asymmetric.expand(2, 6, 6), negative.expand(2, 3, 3)):
        with pytest.raises(ValueError, match="kernel must be"):
            greedy_map(bad, 2)
        assert greedy_map(bad, 2, check=False).shape[-1] == 2
    with pytest.raises(ValueError, match=r"k must be an integer in \[1, 6\]"):  # arguments: checked anyway
        greedy_map(kernel, 7, check=False)


@pytest.mark.parametrize("row", [3, 99])
def test_numpy_fast_path_checks_the_columns_of_a_one_block_kernel(row: int) -> None:
    from torchrl_htse.dpp._greedy import CHECK_BLOCK

    g = torch.Generator().manual_seed(1)
    factor = torch.randn(100, 100, generator=g, dtype=F64)
    kernel = factor @ factor.T / 100
    assert kernel.shape[0] <= CHECK_BLOCK
    picks = greedy_map(kernel, 5).tolist()
    column = next(j for j in picks if j != row)
    asymmetric = kernel.clone()
    asymmetric[row, column] += 1.0  # a column entry of a picked item, in a row the greedy may not read
    with pytest.raises(ValueError, match="kernel must be symmetric"):
        greedy_map(asymmetric, 5)
    asymmetric[row, column] = float("inf")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="kernel must be finite"):
            greedy_map(asymmetric, 5)


def test_diagonal_check_accepts_huge_finite_entries_and_rejects_nan_and_inf() -> None:
    huge = torch.diag(torch.tensor([1e308, 1.5e308], dtype=F64))
    assert greedy_map(huge, 2).tolist() == [1, 0]
    for value in (float("nan"), float("inf"), float("-inf")):
        with pytest.raises(ValueError, match="kernel must be finite"):
            greedy_map(torch.diag(torch.tensor([1.0, value, 2.0], dtype=F64)), 1)
    with pytest.raises(ValueError, match="positive semidefinite"):
        greedy_map(torch.diag(torch.tensor([1.0, -1e-3, 2.0], dtype=F64)), 1)
    assert greedy_map(torch.diag(torch.tensor([1.0, -1e-9, 2.0], dtype=F64)), 1).tolist() == [2]  # rounding


@pytest.mark.parametrize("seed", range(6))
def test_greedy_is_exact_for_one_pick_and_never_beats_the_exact_map(seed: int) -> None:
    kernel = random_kernel(9, seed=seed)
    assert greedy_map(kernel, 1).tolist() == exact_map(kernel, 1)[0]
    for k in (2, 4, 6):
        _, greedy_log_det = greedy_map(kernel, k, return_log_det=True)
        _, best = exact_map(kernel, k)
        assert greedy_log_det.item() <= best + 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_greedy_finds_the_exact_map_on_near_orthogonal_items(seed: int) -> None:
    # Near-orthogonal items: det(L_Y) ~ prod of the diagonal, whose maximiser greedy finds.
    g = torch.Generator().manual_seed(seed)
    n, d = 10, 12
    embedding = torch.eye(n, d, dtype=F64) + 0.03 * torch.randn(n, d, generator=g, dtype=F64)
    quality = torch.rand(n, generator=g, dtype=F64) + 0.5
    kernel = quality[:, None] * (embedding @ embedding.T) * quality[None, :]
    for k in (2, 3, 5):
        assert sorted(greedy_map(kernel, k).tolist()) == exact_map(kernel, k)[0]


def test_greedy_is_exact_on_a_diagonal_kernel() -> None:
    kernel = torch.diag(torch.tensor([0.5, 3.0, 1.0, 2.5, 0.1], dtype=F64))
    for k in range(1, 6):
        assert sorted(greedy_map(kernel, k).tolist()) == exact_map(kernel, k)[0]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 25), data=st.data())
def test_permuting_the_kernel_permutes_the_picks(seed: int, n: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(1, n))
    rank = data.draw(st.integers(1, n))
    kernel = random_kernel(n, rank, seed=seed)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed + 1))
    index, log_det = greedy_map(kernel, k, return_log_det=True)
    index_p, log_det_p = greedy_map(kernel[perm][:, perm], k, return_log_det=True)
    assert perm[index_p].tolist() == index.tolist()
    assert log_det_p.item() == pytest.approx(log_det.item(), rel=1e-9, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-3, 1e3))
def test_scaling_the_kernel_and_eps_together_keeps_the_picks(seed: int, scale: float) -> None:
    kernel = random_kernel(12, 5, seed=seed)
    assert greedy_map(scale * kernel, 8, eps=scale * 1e-10).tolist() == greedy_map(kernel, 8).tolist()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_cuda_matches_cpu(dtype: torch.dtype) -> None:
    kernels = torch.stack([random_kernel(50, rank, seed=rank, dtype=dtype) for rank in (50, 7, 20)])
    index, log_det = greedy_map(kernels.cuda(), 20, eps=1e-3, return_log_det=True)
    cpu_index, cpu_log_det = greedy_map(kernels, 20, eps=1e-3, return_log_det=True)
    assert index.device.type == "cuda"
    assert torch.equal(index.cpu(), cpu_index)
    torch.testing.assert_close(log_det.cpu(), cpu_log_det, rtol=1e-4, atol=1e-4)
    quality, embedding = random_set(40, 6, seed=0, dtype=dtype)
    out = select(quality.cuda(), embedding.cuda(), 10)
    assert torch.equal(out.index.cpu(), select(quality, embedding, 10).index)
