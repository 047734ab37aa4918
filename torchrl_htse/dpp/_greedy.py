"""Fast greedy MAP inference for a DPP by incremental Cholesky updates (Chen, Zhang & Zhou, 2018)."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Literal, overload

import numpy as np
import torch

from torchrl_htse.dpp._checks import SYMMETRY_RTOL, check_eps, check_int, check_tensor, compute_dtype

__all__ = ["greedy_map"]


@torch.no_grad()
def greedy_core(
    diag: torch.Tensor,
    rows: Callable[[torch.Tensor], torch.Tensor],
    k: int,
    eps: float,
    bonus: torch.Tensor | None = None,
    tie_break: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy MAP on a batch of kernels given their diagonals and a way to read one row per kernel.

    Algorithm 1 of Chen et al. (2018). With ``Y`` the items picked so far, ``d2[i]`` is the gain
    ``det(L_{Y+i}) / det(L_Y)`` (the squared Cholesky pivot of ``i``) and row ``t`` of ``c`` is the
    ``t``-th column of the Cholesky factor of ``L_Y`` extended to all items. Each step picks the
    item of largest score, then updates every ``d2`` in ``O(N t)``: ``O(N k^2)`` time and
    ``O(N k)`` memory in total; only ``k - 1`` rows of the kernel are ever read.

    Args:
        diag: the kernel diagonals, ``[B, N]``.
        rows: maps item indices ``[B]`` to the matching kernel rows ``[B, N]``.
        k: the largest number of picks.
        eps: an item is a candidate only while its gain is above ``eps``; a batch element stops at
            its first step without candidates.
        bonus: optional ``[B, N]`` log-weights; when given, the score is ``log(gain) + bonus``
            (the greedy step on ``Diag(exp(bonus / 2)) L Diag(exp(bonus / 2))`` without forming it),
            otherwise the score is the gain itself. The ``eps`` test always applies to the gain.
        tie_break: optional ``[B, N]``; among items of exactly equal best score, the one with the
            largest ``tie_break`` wins (otherwise, and among equal ``tie_break``, the lowest index).

    Returns:
        ``picks``: ``[B, k]`` item indices in pick order, ``-1`` after a batch element stopped;
        ``gains``: ``[B, k]`` the gain of each pick, ``1`` where ``picks`` is ``-1``.
    """
    batch, n = diag.shape
    dtype, device = diag.dtype, diag.device
    arange = torch.arange(batch, device=device)
    neg_inf = torch.tensor(float("-inf"), dtype=dtype, device=device)
    tiny = torch.finfo(dtype).tiny
    d2 = diag.clone()  # picked items are set to -inf, so they are never candidates again
    c = diag.new_zeros(batch, k, n)
    picked, picked_gain, still_active = [], [], []
    active = torch.ones(batch, dtype=torch.bool, device=device)
    for t in range(k):
        if bonus is None:
            gain, j = d2.max(dim=-1)
            if tie_break is not None:
                j = torch.where(d2 == gain.unsqueeze(-1), tie_break, neg_inf).argmax(dim=-1)
            active = active & (gain > eps)
        else:
            best, j = torch.where(d2 > eps, d2.log() + bonus, neg_inf).max(dim=-1)
            gain = d2.gather(-1, j.unsqueeze(-1)).squeeze(-1)
            active = active & (best > neg_inf)
        if not bool(active.any()):
            break
        picked.append(j)
        picked_gain.append(gain)
        still_active.append(active)
        if t + 1 == k:
            break
        # e_i = (L_ji - <c_j, c_i>) / sqrt(d2_j): the new Cholesky column, for every item i.
        e = rows(j)
        if t:
            e = e - torch.bmm(c[arange, :t, j].unsqueeze(1), c[:, :t]).squeeze(1)
        e = e * gain.clamp_min(tiny).rsqrt().unsqueeze(-1)
        c[:, t] = e
        d2 = d2.addcmul(e, e, value=-1)
        d2.index_put_((arange, j), neg_inf)

    picks = torch.full((batch, k), -1, dtype=torch.long, device=device)
    gains = torch.ones(batch, k, dtype=dtype, device=device)
    if picked:
        m, kept = len(picked), torch.stack(still_active, dim=-1)
        picks[:, :m] = torch.where(kept, torch.stack(picked, dim=-1), -1)
        gains[:, :m] = torch.where(kept, torch.stack(picked_gain, dim=-1), 1.0)
    return picks, gains


_FLOAT32 = struct.Struct("f")


def _round_float32(value: float) -> float:
    """``value`` rounded to the nearest float32, as a Python float."""
    return _FLOAT32.unpack(_FLOAT32.pack(value))[0]


@torch.no_grad()
def greedy_single(kernel: torch.Tensor, k: int, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`greedy_core` for one kernel ``[N, N]`` on the CPU, with the same picks and gains.

    The same arithmetic as the batched loop, run in NumPy on the kernel's own memory
    (``Tensor.numpy()`` shares it: no copy): a NumPy call costs well under a microsecond where a
    torch op costs a few, and a step is about ten of them besides its ``O(N t)`` product
    (``L_j. - <c_j, c_.>``: one BLAS matrix-vector product into a preallocated row of ``c``). The
    kernel is only read. Ties go to the lowest index (``argmax`` returns the first maximum, as
    ``max`` does in the batched loop); a NaN gain stops the search (``argmax`` returns the first NaN).

    Returns ``picks`` and ``gains`` shaped ``[1, k]``, padded like :func:`greedy_core`'s.
    """
    matrix = kernel.detach().resolve_neg().numpy()
    n, dtype = matrix.shape[-1], matrix.dtype
    tiny = float(np.finfo(dtype).tiny)
    single = dtype == np.float32
    d2 = matrix.diagonal().copy()  # picked items are set to -inf, so they are never candidates again
    c = np.empty((max(k - 1, 1), n), dtype=dtype)  # row t: the t-th Cholesky column, for every item
    square = np.empty(n, dtype=dtype)
    picks: list[int] = []
    gains: list[float] = []
    # a non-finite row only makes gains NaN or infinite (NaN stops the search); the row check rejects it
    with np.errstate(all="ignore"):
        for t in range(k):
            j = int(d2.argmax())
            gain = float(d2[j])
            if not gain > eps:  # also stops on NaN
                break
            picks.append(j)
            gains.append(gain)
            if t + 1 == k:
                break
            # 1 / sqrt(gain) rounded as the batched loop's rsqrt rounds it in the compute dtype
            root = math.sqrt(max(gain, tiny))
            scale = _round_float32(1.0 / _round_float32(root)) if single else 1.0 / root
            e = c[t]
            if t:
                np.matmul(c[:t, j], c[:t], out=e)
                np.subtract(matrix[j], e, out=e)
                e *= scale
            else:
                np.multiply(matrix[j], scale, out=e)
            np.multiply(e, e, out=square)
            d2 -= square
            d2[j] = -math.inf

    m = len(picks)
    picks_out = torch.full((1, k), -1, dtype=torch.long)
    gains_out = torch.ones(1, k, dtype=kernel.dtype)
    if m:
        picks_out[0, :m] = torch.tensor(picks, dtype=torch.long)
        gains_out[0, :m] = torch.tensor(gains, dtype=kernel.dtype)
    return picks_out, gains_out


def _not_finite(fn: str) -> ValueError:
    return ValueError(f"{fn}: kernel must be finite (no NaN or inf)")


def _negative_diagonal(fn: str) -> ValueError:
    return ValueError(f"{fn}: kernel must be positive semidefinite, got a negative diagonal entry")


def _not_symmetric(fn: str, rtol: float, gap: float) -> ValueError:
    return ValueError(
        f"{fn}: kernel must be symmetric (|L_ij - L_ji| <= {rtol:g} * max_i |L_ii|), got a gap of {gap:.3g}"
    )


def check_diagonal(fn: str, diag: torch.Tensor) -> torch.Tensor:
    """Checks that the diagonals ``[B, N]`` are finite and non-negative; returns ``max |L_ii|`` per kernel."""
    scale = diag.abs().amax(dim=-1)  # NaN and inf propagate into it
    rtol = SYMMETRY_RTOL[diag.dtype]
    if not bool((torch.isfinite(scale) & (diag >= -rtol * scale.unsqueeze(-1)).all(dim=-1)).all()):
        if not bool(torch.isfinite(scale).all()):
            raise _not_finite(fn)
        raise _negative_diagonal(fn)
    return scale


def check_read_rows(fn: str, kernel: torch.Tensor, picks: torch.Tensor, scale: torch.Tensor) -> None:
    """Checks the kernel rows of the picked items: finite, and equal to the matching columns.

    These rows and the diagonal are the only entries the greedy reads, so the result equals the
    result for the symmetric kernel that agrees with them; checking them keeps the cost
    ``O(N k)`` where a full check would be ``O(N^2)``. Padding (``-1``) checks row 0, a real row.

    The columns are read with ``gather`` along the rows, in increasing index order: each row of the
    kernel is visited once, left to right, which is several times faster than reading the
    columns one after the other on a large kernel.
    """
    batch, n = kernel.shape[0], kernel.shape[-1]
    index = picks.clamp_min(0).sort(dim=-1).values  # [B, k]; the order does not change the check
    m = index.shape[-1]
    rows = kernel[torch.arange(batch, device=kernel.device).unsqueeze(-1), index]  # [B, k, N]: L_j.
    columns = kernel.gather(2, index.unsqueeze(1).expand(batch, n, m))  # [B, N, k]: L_.j
    gap = rows.sub_(columns.transpose(1, 2)).abs_()  # NaN if either is
    rtol = SYMMETRY_RTOL[kernel.dtype]
    worst = gap.amax(dim=(1, 2)) if gap.numel() else scale.new_zeros(batch)  # amax propagates NaN
    if not bool((worst <= rtol * scale).all()):
        if not bool(torch.isfinite(gap).all()):
            raise _not_finite(fn)
        raise _not_symmetric(fn, rtol, gap.max().item())


#: Rows of the kernel per block of :func:`check_read_rows_numpy`: the block's gap ``[256, k]`` and the
#: matching slice of the picked rows stay in cache, where one ``[N, k]`` pass reads the picked rows
#: across, k rows at a time (1.2-1.8x slower at N = 2000, k = 100 and N = 5000, k = 200).
CHECK_BLOCK = 256


def check_diagonal_numpy(fn: str, matrix: np.ndarray, rtol: float) -> float:
    """:func:`check_diagonal` for one kernel ``[N, N]`` as a NumPy array; returns ``max |L_ii|``."""
    diag = matrix.diagonal()
    scale = float(np.abs(diag).max())  # NaN and inf propagate into it
    if not math.isfinite(scale):
        raise _not_finite(fn)
    if not bool((diag >= -rtol * scale).all()):
        raise _negative_diagonal(fn)
    return scale


def check_read_rows_numpy(fn: str, matrix: np.ndarray, picks: np.ndarray, rtol: float, scale: float) -> None:
    """:func:`check_read_rows` for one kernel ``[N, N]`` as a NumPy array: the same test and messages.

    The picked rows ``L_j.`` are copied whole; the columns ``L_.j`` are read in blocks of
    :data:`CHECK_BLOCK` rows, each row left to right in increasing index order. That read, ``N k``
    entries spread over a large part of the kernel's cache lines once ``k`` is in the hundreds, is
    the check's cost: half a sweep over the whole kernel or more, as a kernel
    that has left the cache comes back from memory. A failing block stops the scan; the error is
    then worked out on all the entries, as :func:`check_read_rows` does.
    """
    index = np.sort(picks.clip(min=0))  # padding (-1) checks row 0, as in check_read_rows
    rows = matrix[index]  # [k, N]: L_j.
    limit = rtol * scale
    with np.errstate(all="ignore"):  # inf - inf is NaN, and fails the test as it should
        for start in range(0, matrix.shape[0], CHECK_BLOCK):
            gap = matrix[start : start + CHECK_BLOCK, index]  # [block, k]: L_.j
            gap -= rows[:, start : start + CHECK_BLOCK].T
            if not float(np.abs(gap, out=gap).max()) <= limit:  # also fails on NaN
                break
        else:
            return
        gap = np.abs(matrix[:, index] - rows.T)
    if not bool(np.isfinite(gap).all()):
        raise _not_finite(fn)
    raise _not_symmetric(fn, rtol, float(gap.max()))


@overload
def greedy_map(
    kernel: torch.Tensor, k: int, eps: float = ..., *, return_log_det: Literal[False] = ...
) -> torch.Tensor: ...
@overload
def greedy_map(
    kernel: torch.Tensor, k: int, eps: float = ..., *, return_log_det: Literal[True]
) -> tuple[torch.Tensor, torch.Tensor]: ...
def greedy_map(
    kernel: torch.Tensor, k: int, eps: float = 1e-10, *, return_log_det: bool = False
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Greedy MAP inference for a DPP: approximately ``argmax_{|Y| <= k} det(L_Y)``, the paper's Eq. (1).

    HTSE's selection (Eq. (9)) is this search on the kernel ``L'``; :func:`select` runs it there.

    Fast greedy MAP of Chen, Zhang & Zhou ("Fast greedy MAP inference for determinantal point
    process to improve recommendation diversity", NeurIPS 2018): incremental Cholesky updates,
    ``O(N k^2)`` time and ``O(N k)`` memory beyond the kernel. The first pick is the item with the
    largest diagonal entry; each next pick maximises the gain ``det(L_{Y+j}) / det(L_Y)``. The
    search stops early, returning fewer than ``k`` items, as soon as the best gain is not above
    ``eps`` (the kernel's rank is used up). Ties go to the lowest index.

    Args:
        kernel: a positive semidefinite kernel ``[N, N]`` or a batch of them ``[..., N, N]``; float32
            and float64 are computed in their own precision, other dtypes in float32.
        k: the largest number of items to pick, in ``[1, N]``.
        eps: stopping threshold on the gain, in ``[0, inf)``. It is absolute: scale it with the
            kernel. In float32 a rank-deficient kernel leaves gains of about ``1e-7 * max(diag)``
            instead of zero, so raise ``eps`` to about ``1e-5 * max(diag)`` there.

    Keyword Args:
        return_log_det: also return ``log det(L_Y)`` of the picked set (``0`` for an empty set).

    Returns:
        The picked indices in pick order, a LongTensor ``[..., m]`` where ``m <= k`` is the largest
        number of picks over the batch; a batch element that stopped earlier is padded with ``-1``
        (its count is ``(index >= 0).sum(-1)``). For a single kernel there is no padding: ``m`` is
        its own count. With ``return_log_det=True``, a tuple ``(index, log_det)``, ``log_det`` of
        shape ``[...]`` in the compute dtype.

    Raises:
        ValueError: if the kernel is not a square float tensor, has a non-finite or negative diagonal
            entry, or is not symmetric or finite on the rows the greedy reads (the picked items'
            rows; other entries cannot change the result and are not checked, which keeps the
            checks ``O(N k)``); if ``k`` or ``eps`` is out of range. Positive semidefiniteness is
            not checked beyond the diagonal.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp import greedy_map
        >>> emb = torch.tensor([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0]])
        >>> kernel = emb @ emb.T
        >>> greedy_map(kernel, k=2)
        tensor([0, 2])
        >>> greedy_map(kernel, k=3)  # the kernel has rank 2: the search stops after two picks
        tensor([0, 2])
        >>> index, log_det = greedy_map(kernel, k=2, return_log_det=True)
        >>> round(log_det.item(), 4)  # log det of [[1, 0], [0, 1]]
        0.0
        >>> greedy_map(torch.stack([kernel, torch.eye(3)]), k=3)  # a batch, padded with -1
        tensor([[ 0,  2, -1],
                [ 0,  1,  2]])
    """
    fn = "greedy_map"
    kernel = check_tensor(fn, "kernel", kernel, min_ndim=2, finite=False)
    if kernel.shape[-1] != kernel.shape[-2]:
        raise ValueError(f"{fn}: kernel must be square [..., N, N], got shape {tuple(kernel.shape)}")
    n = kernel.shape[-1]
    k = check_int(fn, "k", k, 1, n)
    eps = check_eps(fn, eps)
    batch_shape = kernel.shape[:-2]
    kernel = kernel.to(compute_dtype(kernel)).reshape(-1, n, n)
    if kernel.shape[0] == 1 and kernel.device.type == "cpu":
        matrix = kernel[0].detach().resolve_neg().numpy()  # the kernel's own memory: no copy
        rtol = SYMMETRY_RTOL[kernel.dtype]
        scale = check_diagonal_numpy(fn, matrix, rtol)
        picks, gains = greedy_single(kernel[0], k, eps)
        check_read_rows_numpy(fn, matrix, picks[0].numpy(), rtol, scale)
    else:
        diag = torch.diagonal(kernel, dim1=-2, dim2=-1)
        scale = check_diagonal(fn, diag)
        arange = torch.arange(kernel.shape[0], device=kernel.device)
        picks, gains = greedy_core(diag, lambda j: kernel[arange, j], k, eps)
        check_read_rows(fn, kernel, picks, scale)

    m = int((picks >= 0).sum(-1).max()) if picks.numel() else 0
    index = picks[:, :m].reshape(*batch_shape, m)
    if not return_log_det:
        return index
    return index, gains.log().sum(-1).reshape(batch_shape)
