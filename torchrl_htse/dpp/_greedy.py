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

#: The smallest positive normal number of each compute dtype: a gain's floor before its inverse square root.
_TINY = {np.dtype(dtype): float(np.finfo(dtype).tiny) for dtype in (np.float32, np.float64)}
_NUMPY_DTYPE = {torch.float32: np.float32, torch.float64: np.float64}


def _round_float32(value: float) -> float:
    """``value`` rounded to the nearest float32, as a Python float."""
    return _FLOAT32.unpack(_FLOAT32.pack(value))[0]


def greedy_numpy(matrix: np.ndarray, k: int, eps: float) -> tuple[list[int], list[float]]:
    """:func:`greedy_core` for one kernel ``[N, N]`` given as a float32 or float64 NumPy array.

    The same arithmetic as the batched loop, so the same picks, with about ten NumPy calls a step
    (a NumPy call costs well under a microsecond where a torch op costs a few): one BLAS
    matrix-vector product ``<c_j, c_.>`` written into a preallocated row of ``c``, then in-place
    updates. ``matrix`` is only read; a view of a tensor's memory (``Tensor.numpy()``) is not
    copied. Ties go to the lowest index (``argmax`` returns the first maximum, as ``max`` does in
    the batched loop); a NaN gain stops the search (``argmax`` returns the first NaN). A non-finite
    entry only makes gains NaN or infinite, so NumPy's floating-point warnings are best turned off
    (``np.errstate``) where the kernel is not known to be finite.

    Returns:
        ``picks``, the item indices in pick order (at most ``k``), and ``gains``, the gain of each.

    Examples:
        >>> import numpy as np
        >>> greedy_numpy(np.diag([1.0, 3.0, 2.0]), k=3, eps=1e-10)
        ([1, 2, 0], [3.0, 2.0, 1.0])
    """
    n, dtype = matrix.shape[-1], matrix.dtype
    tiny = _TINY[dtype]
    single = dtype == np.float32
    d2 = matrix.diagonal().copy()  # picked items are set to -inf, so they are never candidates again
    c = np.empty((max(k - 1, 1), n), dtype=dtype)  # row t: the t-th Cholesky column, for every item
    square = np.empty(n, dtype=dtype)
    argmax, dot, subtract, multiply = d2.argmax, np.dot, np.subtract, np.multiply
    picks: list[int] = []
    gains: list[float] = []
    for t in range(k):
        j = int(argmax())
        gain = d2.item(j)
        if not gain > eps:  # also stops on NaN
            break
        picks.append(j)
        gains.append(gain)
        if t + 1 == k:
            break
        # 1 / sqrt(gain) rounded as the batched loop's rsqrt rounds it in the compute dtype
        root = math.sqrt(gain if gain > tiny else tiny)
        scale = _round_float32(1.0 / _round_float32(root)) if single else 1.0 / root
        e = c[t]
        if t:
            dot(c[:t, j], c[:t], out=e)  # the same BLAS product as ``@``, into c's own row
            subtract(matrix[j], e, out=e)
            multiply(e, scale, out=e)
        else:
            multiply(matrix[j], scale, out=e)
        multiply(e, e, out=square)
        subtract(d2, square, out=d2)
        d2[j] = -math.inf
    return picks, gains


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
#: across, k rows at a time (docs/performance.md#dpp-selection). A kernel of at most this many rows is
#: checked in one block.
CHECK_BLOCK = 256


def check_diagonal_numpy(fn: str, matrix: np.ndarray, rtol: float) -> float:
    """:func:`check_diagonal` for one kernel ``[N, N]`` as a NumPy array; returns ``max |L_ii|``.

    ``argmin`` and ``argmax`` (cheaper than a NumPy reduction on a small kernel) find the smallest and
    largest entry; both return the first NaN if there is one.
    """
    diag = matrix.diagonal()
    low, high = diag.item(diag.argmin()), diag.item(diag.argmax())
    scale = max(high, -low)
    if not (math.isfinite(low) and math.isfinite(high)):  # NaN propagates into both
        raise _not_finite(fn)
    if low < -rtol * scale:
        raise _negative_diagonal(fn)
    return scale


def _above(gap: np.ndarray, limit: float) -> bool:
    """Whether the largest ``|gap|`` is above ``limit`` or NaN; ``gap`` becomes ``|gap|`` in place."""
    np.abs(gap, out=gap)
    return not gap.item(gap.argmax()) <= limit  # argmax returns the first NaN, which fails the test


def check_read_rows_numpy(fn: str, matrix: np.ndarray, picks: list[int], rtol: float, scale: float) -> None:
    """:func:`check_read_rows` for one kernel ``[N, N]`` as a NumPy array: the same test and messages.

    The columns ``L_.j`` are read in blocks of :data:`CHECK_BLOCK` rows, each row left to right in
    increasing index order, and compared with the matching slice of the picked rows ``L_j.``. That
    read, ``N k`` entries spread over a large part of the kernel's cache lines once ``k`` is in the
    hundreds, is the check's cost: a quarter (float64) to a half (float32) of the greedy's own time
    at N = 5000, k = 200. A failing block stops the scan; the error is then worked out on all the
    entries, as :func:`check_read_rows` does. A kernel of one block reads its columns as rows of its
    transpose, the cheapest gather there. NumPy's floating-point warnings must be off
    (``inf - inf`` is NaN, and fails the test as it should).
    """
    if not picks:
        return  # no row was read
    index = np.array(sorted(picks))
    limit = rtol * scale
    if matrix.shape[0] <= CHECK_BLOCK:
        gap = matrix.take(index, axis=0)  # [k, N]: L_j.; take copies whole rows, faster than [index]
        gap -= matrix.T[index]  # L_.j
        if not _above(gap, limit):
            return
    else:
        for start in range(0, matrix.shape[0], CHECK_BLOCK):
            block = slice(start, start + CHECK_BLOCK)
            gap = matrix[block, index]  # [block, k]: L_.j
            gap -= matrix[index, block].T  # L_j.
            if _above(gap, limit):
                break
        else:
            return
        gap = np.abs(matrix[:, index] - matrix[index].T)
    if not bool(np.isfinite(gap).all()):
        raise _not_finite(fn)
    raise _not_symmetric(fn, rtol, float(gap.max()))


def greedy_map_numpy(
    fn: str, kernel: torch.Tensor, k: int, eps: float, check: bool
) -> tuple[torch.Tensor, list[float]]:
    """:func:`greedy_map` for one float32 or float64 kernel ``[N, N]`` on the CPU, in NumPy.

    Runs on the kernel's own memory (``Tensor.numpy()`` shares it: no copy, and the kernel is only
    read); the checks are those of the batched path.

    Returns:
        The picks ``[m]`` as a LongTensor, and their gains.
    """
    if kernel.requires_grad:
        kernel = kernel.detach()
    if kernel.is_neg():
        kernel = kernel.resolve_neg()
    matrix = kernel.numpy()
    with np.errstate(all="ignore"):  # a non-finite entry makes NaN or inf, which the checks report
        if not check:
            picks, gains = greedy_numpy(matrix, k, eps)
        else:
            rtol = SYMMETRY_RTOL[kernel.dtype]
            scale = check_diagonal_numpy(fn, matrix, rtol)
            picks, gains = greedy_numpy(matrix, k, eps)
            check_read_rows_numpy(fn, matrix, picks, rtol, scale)
    return torch.from_numpy(np.array(picks, dtype=np.int64)), gains


def greedy_map_batched(
    fn: str, kernel: torch.Tensor, k: int, eps: float, check: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`greedy_map` for a batch of kernels ``[B, N, N]`` in the compute dtype, on any device.

    Returns:
        ``picks`` and ``gains`` ``[B, k]``, padded as :func:`greedy_core` pads them.
    """
    diag = torch.diagonal(kernel, dim1=-2, dim2=-1)
    scale = check_diagonal(fn, diag) if check else None
    arange = torch.arange(kernel.shape[0], device=kernel.device)
    picks, gains = greedy_core(diag, lambda j: kernel[arange, j], k, eps)
    if scale is not None:
        check_read_rows(fn, kernel, picks, scale)
    return picks, gains


@overload
def greedy_map(
    kernel: torch.Tensor,
    k: int,
    eps: float = ...,
    *,
    return_log_det: Literal[False] = ...,
    check: bool = ...,
) -> torch.Tensor: ...
@overload
def greedy_map(
    kernel: torch.Tensor, k: int, eps: float = ..., *, return_log_det: Literal[True], check: bool = ...
) -> tuple[torch.Tensor, torch.Tensor]: ...
def greedy_map(
    kernel: torch.Tensor, k: int, eps: float = 1e-10, *, return_log_det: bool = False, check: bool = True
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
        check: check the kernel's entries (see Raises). Reading the picked columns touches a large
            part of the kernel's memory and can cost up to as much as the greedy itself
            (``benchmarks/dpp_speed.py``). ``False`` skips these
            checks, for a kernel known to be valid (built symmetric and finite), and gives the same
            picks on it; on an invalid kernel the picks are then unspecified. The shape, dtype,
            ``k`` and ``eps`` are checked either way.

    Returns:
        The picked indices in pick order, a LongTensor ``[..., m]`` where ``m <= k`` is the largest
        number of picks over the batch; a batch element that stopped earlier is padded with ``-1``
        (its count is ``(index >= 0).sum(-1)``). For a single kernel there is no padding: ``m`` is
        its own count. With ``return_log_det=True``, a tuple ``(index, log_det)``, ``log_det`` of
        shape ``[...]`` in the compute dtype.

    Raises:
        ValueError: if the kernel is not a square real tensor; if ``k`` or ``eps`` is out of range;
            unless ``check=False``, if the kernel has a non-finite or negative diagonal entry, or
            is not symmetric or finite on the rows the greedy reads (the picked items' rows against
            the matching columns; other entries cannot change the result and are not checked, which
            keeps the checks ``O(N k)``). Positive semidefiniteness is not checked beyond the
            diagonal.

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
        >>> greedy_map(kernel, k=2, check=False)  # a kernel known to be valid: the same picks
        tensor([0, 2])
    """
    fn = "greedy_map"
    kernel = check_tensor(fn, "kernel", kernel, min_ndim=2, finite=False)
    shape = kernel.shape
    n = shape[-1]
    if n != shape[-2]:
        raise ValueError(f"{fn}: kernel must be square [..., N, N], got shape {tuple(shape)}")
    k = check_int(fn, "k", k, 1, n)
    eps = check_eps(fn, eps)
    batch_shape = shape[:-2]
    if kernel.dtype is not torch.float64 and kernel.dtype is not torch.float32:
        kernel = kernel.to(compute_dtype(kernel))
    if kernel.is_cpu and kernel.numel() == n * n:  # one kernel on the CPU: NumPy, no torch op a step
        index, gains = greedy_map_numpy(fn, kernel.reshape(n, n) if batch_shape else kernel, k, eps, check)
        if batch_shape:
            index = index.reshape(*batch_shape, index.numel())  # the batch holds one kernel
        if not return_log_det:
            return index
        log_gains = np.log(np.array(gains, dtype=_NUMPY_DTYPE[kernel.dtype]))  # in the compute dtype
        return index, torch.from_numpy(log_gains.sum(keepdims=True)).reshape(batch_shape)

    picks, gains = greedy_map_batched(fn, kernel.reshape(-1, n, n), k, eps, check)
    m = int((picks >= 0).sum(-1).max()) if picks.numel() else 0
    index = picks[:, :m].reshape(*batch_shape, m)
    if not return_log_det:
        return index
    return index, gains.log().sum(-1).reshape(batch_shape)
