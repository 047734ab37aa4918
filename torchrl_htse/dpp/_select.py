"""HTSE's selection step: exactly k diverse, high-quality candidates (paper Eq. 9)."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchrl_htse.dpp._checks import SELECT_EPS, check_eps, check_int, check_theta, compute_dtype
from torchrl_htse.dpp._greedy import greedy_core
from torchrl_htse.dpp._kernel import (
    QualityScale,
    _check_pair,
    check_quality_scale,
    normalize_embedding,
    scale_quality,
    theta_to_beta,
)

__all__ = ["SelectResult", "select"]


class SelectResult(NamedTuple):
    """What :func:`select` returns.

    Attributes:
        index: ``[..., k]`` the chosen candidates: the greedy picks in pick order, then the quality fill.
        log_det: ``[...]`` ``log det(L'_D)`` of the chosen set; ``-inf`` where the fill was needed
            (the set is then singular to working precision).
        num_greedy: ``[...]`` how many of the ``k`` came from the greedy; the rest are the fill.
    """

    index: torch.Tensor
    log_det: torch.Tensor
    num_greedy: torch.Tensor


def select(
    quality: torch.Tensor,
    embedding: torch.Tensor,
    k: int,
    theta: float = 0.5,
    *,
    quality_scale: QualityScale = "standardize",
    eps: float | None = None,
) -> SelectResult:
    """Chooses exactly ``k`` candidates that are good and different: ``argmax_{|D| = k} det(L'_D)``, Eq. (9).

    Runs the fast greedy MAP (see :func:`greedy_map`) on ``L' = Diag(exp(beta r)) S Diag(exp(beta r))``
    (:func:`quality_diversity_kernel`) without forming it: the Cholesky updates run on the cosine
    similarities ``S`` (one ``O(N d)`` row per step from the embeddings, no ``N x N`` matrix) and
    each candidate's score is ``2 beta r_j + log(gain_j)``, the log of its gain under ``L'``. This
    stays exact where ``exp(beta r)`` would overflow (``theta`` close to 1) and makes ``eps`` a
    test on diversity alone, whatever the qualities.

    Similarity enters through determinants, so only the angle between embeddings counts and
    opposite directions (cosine ``-1``) are as redundant as equal ones.

    When the similarities run out of rank before ``k`` picks (embedding dim below ``k``, duplicate
    or zero embeddings), the remaining slots are filled by quality, best first, among the
    candidates not yet chosen.

    Args:
        quality: raw qualities ``[..., N]`` (e.g. returns); scaled within each set, see ``quality_scale``.
        embedding: embeddings ``[..., N, d]``, normalised here; a zero vector has no direction and is
            only ever chosen by the quality fill.
        k: how many to choose, in ``[1, N]``.
        theta: the quality-diversity trade-off of Eq. (8), in ``[0, 1)``: ``0`` is diversity alone
            (quality only breaks exact ties, as in the limit ``theta -> 0+``), values near ``1``
            approach the top-``k`` by quality. The paper uses ``0.5``.

    Keyword Args:
        quality_scale: how ``quality`` becomes the paper's scaled returns ``r``, see
            :func:`scale_quality`; the default standardises within the set.
        eps: stopping threshold on the diversity gain ``det(S_{D+j}) / det(S_D)``, which lies in
            ``[0, 1]``; a candidate whose gain is not above it counts as linearly dependent on the
            chosen ones. ``None`` (default) means ``1e-10`` for float64 and ``1e-5`` otherwise.

    Returns:
        A :class:`SelectResult` ``(index, log_det, num_greedy)``; ``log_det`` in the compute dtype
        (float64 for float64 embeddings, float32 otherwise).

    Raises:
        ValueError: on mismatched shapes, non-finite entries, or ``k``, ``theta``, ``eps`` out of range.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp import select
        >>> emb = torch.tensor([[1.0, 0.0], [1.0, 0.01], [0.0, 1.0]])  # 0 and 1 nearly the same
        >>> quality = torch.tensor([1.0, 0.9, 0.2])
        >>> select(quality, emb, k=2).index  # the best one, then the different one
        tensor([0, 2])
        >>> select(quality, emb, k=2, theta=0.99).index  # quality first
        tensor([0, 1])
        >>> out = select(quality, emb, k=3, theta=0.0)  # the embeddings span 2 dims: 1 is a fill
        >>> out.index, out.num_greedy
        (tensor([0, 2, 1]), tensor(2))
        >>> select(quality.expand(5, 3), emb.expand(5, 3, 2), k=2).index.shape  # batched
        torch.Size([5, 2])
    """
    fn = "select"
    _check_pair(fn, quality, embedding)
    n = quality.shape[-1]
    if n == 0:
        raise ValueError(
            f"{fn}: the candidate set is empty (quality has shape {tuple(quality.shape)}); select needs N >= 1"
        )
    k = check_int(fn, "k", k, 1, n)
    check_quality_scale(fn, "quality_scale", quality_scale)
    beta = theta_to_beta(check_theta(fn, theta))
    dtype = compute_dtype(embedding)
    eps = SELECT_EPS[dtype] if eps is None else check_eps(fn, eps)

    batch_shape, d = quality.shape[:-1], embedding.shape[-1]
    batch = math.prod(batch_shape)
    # The selection is discrete: nothing here is differentiated.
    r = scale_quality(quality.detach().to(dtype), quality_scale).reshape(batch, n)
    unit = normalize_embedding(embedding.detach().to(dtype)).reshape(batch, n, d)
    arange = torch.arange(batch, device=unit.device)

    def rows(j: torch.Tensor) -> torch.Tensor:  # S_j. = <z_j, z_.>, [B, N]
        return torch.bmm(unit, unit[arange, j].unsqueeze(-1)).squeeze(-1)

    # S_ii is exactly 1 (0 for a zero embedding): rounding must not decide the first pick.
    diag = (unit.abs().amax(-1) > 0).to(dtype)
    if beta > 0:
        picks, gains = greedy_core(diag, rows, k, eps, bonus=2.0 * beta * r)
    else:  # diversity alone; among equally diverse candidates the better one wins (the theta -> 0+ limit)
        picks, gains = greedy_core(diag, rows, k, eps, tie_break=r)
    num_greedy = (picks >= 0).sum(-1)

    # log det(L'_D) = sum over picks of (2 beta r_j + log gain_j); -inf once the fill is needed.
    picked_r = torch.where(picks >= 0, torch.gather(r, -1, picks.clamp_min(0)), 0.0)
    log_det = gains.log().sum(-1) + 2.0 * beta * picked_r.sum(-1)
    log_det = torch.where(num_greedy == k, log_det, float("-inf"))

    index = picks
    if bool((num_greedy < k).any()):
        # Fill slots num_greedy..k-1 with the best remaining candidates by quality (stable: ties by index).
        taken = torch.zeros(batch, n + 1, dtype=torch.bool, device=unit.device)  # column n: padding
        taken.scatter_(-1, torch.where(picks >= 0, picks, n), True)
        taken = taken[:, :n]
        by_quality = torch.argsort(r.masked_fill(taken, float("-inf")), dim=-1, descending=True, stable=True)
        slot = torch.arange(k, device=unit.device)
        fill = torch.gather(by_quality, -1, (slot - num_greedy.unsqueeze(-1)).clamp_min(0))
        index = torch.where(slot < num_greedy.unsqueeze(-1), picks, fill)
    return SelectResult(
        index.reshape(*batch_shape, k), log_det.reshape(batch_shape), num_greedy.reshape(batch_shape)
    )
