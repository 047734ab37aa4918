"""The quality-diversity DPP kernel of HTSE (paper Eq. 6-8) and the pieces it is made of."""

from __future__ import annotations

from typing import Literal, get_args

import torch

from torchrl_htse.dpp._checks import check_tensor, check_theta, compute_dtype

__all__ = [
    "QualityScale",
    "normalize_embedding",
    "quality_diversity_kernel",
    "quality_diversity_log_det",
    "scale_quality",
    "theta_to_beta",
]

#: How raw qualities (e.g. returns) are turned into the paper's "scaled returns" ``r``.
QualityScale = Literal["standardize", "minmax", "none"]
_QUALITY_SCALES = get_args(QualityScale)

#: Embeddings whose norm is below this are treated as the zero vector (no direction, no diversity).
_NORM_EPS = 1e-12


def theta_to_beta(theta: float) -> float:
    """The quality weight ``beta = theta / (2 (1 - theta))`` of the kernel ``L'`` (defined with Eq. (8)).

    With it, ``log det(L'_D) = (theta * sum_{i in D} r_i + (1 - theta) * log det(S_D)) / (1 - theta)``,
    the trade-off of Eq. (8): ``theta = 0`` is diversity alone, ``theta -> 1`` quality alone.

    Args:
        theta: the quality-diversity trade-off, in ``[0, 1)``.

    Returns:
        ``beta`` in ``[0, inf)``.

    Raises:
        ValueError: if ``theta`` is outside ``[0, 1)``.

    Examples:
        >>> from torchrl_htse.dpp import theta_to_beta
        >>> theta_to_beta(0.0), theta_to_beta(0.5), theta_to_beta(0.75)
        (0.0, 0.5, 1.5)
    """
    theta = check_theta("theta_to_beta", theta)
    return theta / (2.0 * (1.0 - theta))


def scale_quality(quality: torch.Tensor, mode: QualityScale = "standardize") -> torch.Tensor:
    """Scales raw qualities within each candidate set (the last dim) into the paper's ``r``.

    The kernel weighs item ``i`` by ``exp(beta * r_i)``, so raw returns of ``-1e4`` would underflow
    and the trade-off would depend on the reward's units. Scaling within the set removes both.

    Args:
        quality: raw qualities ``[..., N]``.
        mode: ``"standardize"`` (zero mean, unit standard deviation; the default), ``"minmax"``
            (to ``[0, 1]``) or ``"none"`` (as given). A set whose qualities are all equal scales to
            zeros.

    Returns:
        The scaled qualities, same shape, floating point.

    Raises:
        ValueError: if ``mode`` is unknown or ``quality`` has no dims.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp import scale_quality
        >>> q = torch.tensor([-10000.0, -9000.0, -8000.0])
        >>> scale_quality(q)
        tensor([-1.2247,  0.0000,  1.2247])
        >>> scale_quality(q, "minmax")
        tensor([0.0000, 0.5000, 1.0000])
    """
    check_quality_scale("scale_quality", "mode", mode)
    if quality.ndim < 1:
        raise ValueError(f"scale_quality: quality must have at least 1 dim, got shape {tuple(quality.shape)}")
    if not quality.is_floating_point():
        quality = quality.to(torch.get_default_dtype())
    if mode == "none" or quality.shape[-1] == 0:
        return quality
    # in float64: the variance of float32 returns above ~1e19 overflows, and the qualities would be lost
    wide = quality.to(torch.float64)
    if mode == "standardize":
        centred = wide - wide.mean(dim=-1, keepdim=True)
        spread = centred.square().mean(dim=-1, keepdim=True).sqrt()
    else:
        centred = wide - wide.amin(dim=-1, keepdim=True)
        spread = wide.amax(dim=-1, keepdim=True) - wide.amin(dim=-1, keepdim=True)
    return (centred / torch.where(spread > 0, spread, torch.ones_like(spread))).to(quality.dtype)


def check_quality_scale(fn: str, name: str, value: object) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is one of :data:`_QUALITY_SCALES`."""
    if value not in _QUALITY_SCALES:
        raise ValueError(f"{fn}: {name} must be one of {_QUALITY_SCALES}, got {value!r}")


def normalize_embedding(embedding: torch.Tensor) -> torch.Tensor:
    """Unit-length embeddings ``z_i / ||z_i||`` (the paper's ``Z'``); a zero vector stays zero, never NaN.

    Vectors of norm below ``1e-12`` count as zero, so every row is either unit-length or zero.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp._kernel import normalize_embedding
        >>> normalize_embedding(torch.tensor([[3.0, 4.0], [0.0, 0.0]]))
        tensor([[0.6000, 0.8000],
                [0.0000, 0.0000]])
    """
    norm = torch.linalg.vector_norm(embedding, dim=-1, keepdim=True)
    return torch.where(norm >= _NORM_EPS, embedding / norm.clamp_min(_NORM_EPS), 0.0)


def _check_pair(fn: str, quality: torch.Tensor, embedding: torch.Tensor) -> None:
    check_tensor(fn, "quality", quality, min_ndim=1)
    check_tensor(fn, "embedding", embedding, min_ndim=2)
    if embedding.shape[:-1] != quality.shape:
        raise ValueError(
            f"{fn}: quality must have shape embedding.shape[:-1] = {tuple(embedding.shape[:-1])} "
            f"(embedding is [..., N, d], quality [..., N]), got {tuple(quality.shape)}"
        )


def quality_diversity_kernel(
    quality: torch.Tensor,
    embedding: torch.Tensor,
    theta: float = 0.5,
    *,
    quality_scale: QualityScale = "standardize",
) -> torch.Tensor:
    """The HTSE kernel ``L' = Diag(exp(beta r)) S Diag(exp(beta r))``: Eq. (6) with ``exp(beta r)`` as quality.

    ``L'_ij = exp(beta r_i) exp(beta r_j) <z_i, z_j>`` where ``<z_i, z_j>`` is the cosine similarity
    ``S_ij`` of the embeddings (normalised here), ``r = scale_quality(quality)`` and
    ``beta = theta / (2 (1 - theta))``. The kernel is a Gram matrix, hence positive semidefinite.
    A zero embedding gives a zero row and column (never NaN): that item adds no diversity.

    For ``theta`` close to 1, ``exp(beta r)`` overflows the kernel; :func:`select` works in log space
    and does not need the kernel at all.

    Args:
        quality: raw qualities ``[..., N]``.
        embedding: embeddings ``[..., N, d]``.
        theta: the quality-diversity trade-off of Eq. (8), in ``[0, 1)``; the paper uses ``0.5``.

    Keyword Args:
        quality_scale: how ``quality`` becomes ``r``, see :func:`scale_quality`.

    Returns:
        The kernel ``[..., N, N]``, float64 for float64 embeddings and float32 otherwise.

    Raises:
        ValueError: on mismatched shapes, non-finite entries or ``theta`` outside ``[0, 1)``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp import quality_diversity_kernel
        >>> emb = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
        >>> kernel = quality_diversity_kernel(torch.tensor([1.0, 2.0, 3.0]), emb, theta=0.5)
        >>> kernel.shape
        torch.Size([3, 3])
        >>> kernel.diagonal()  # exp(2 beta r) with r = standardised quality
        tensor([0.2938, 1.0000, 3.4033])
        >>> kernel[0, 2].item()  # orthogonal embeddings
        0.0
    """
    fn = "quality_diversity_kernel"
    _check_pair(fn, quality, embedding)
    beta = theta_to_beta(check_theta(fn, theta))
    check_quality_scale(fn, "quality_scale", quality_scale)
    dtype = compute_dtype(embedding)
    r = scale_quality(quality.to(dtype), quality_scale)
    unit = normalize_embedding(embedding.to(dtype))
    weighted = torch.exp(beta * r).unsqueeze(-1) * unit  # B_i = exp(beta r_i) z_i, so L' = B B^T
    return weighted @ weighted.transpose(-2, -1)


def quality_diversity_log_det(
    quality: torch.Tensor,
    embedding: torch.Tensor,
    index: torch.Tensor,
    theta: float = 0.5,
    *,
    quality_scale: QualityScale = "standardize",
) -> torch.Tensor:
    """``log det(L'_D) = 2 beta sum_{i in D} r_i + log det(S_D)``: Eq. (7) for the kernel ``L'``.

    Eq. (7) splits the log-probability of a set ``D`` into a quality term and a diversity term;
    with ``L'`` the quality term is ``sum_i log(exp(beta r_i)^2)``, and times ``1 - theta`` the
    whole is Eq. (8): ``theta sum_i r_i + (1 - theta) log det(S_D)``. Computed in this split form
    it stays finite where the kernel itself would overflow (``theta`` close to 1). ``r`` is scaled
    over the whole candidate set, not over ``D``.

    Args:
        quality: raw qualities ``[..., N]``.
        embedding: embeddings ``[..., N, d]``.
        index: the set ``D``, indices ``[..., m]`` into the candidates (no ``-1`` padding).
        theta: the quality-diversity trade-off, in ``[0, 1)``.

    Keyword Args:
        quality_scale: how ``quality`` becomes ``r``, see :func:`scale_quality`.

    Returns:
        ``log det(L'_D)`` of shape ``[...]``; ``-inf`` where ``S_D`` is singular.

    Raises:
        ValueError: on mismatched shapes, out-of-range indices or ``theta`` outside ``[0, 1)``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp import quality_diversity_kernel, quality_diversity_log_det
        >>> quality, emb = torch.tensor([0.0, 1.0, 2.0]), torch.eye(3)
        >>> round(quality_diversity_log_det(quality, emb, torch.tensor([1, 2])).item(), 4)  # 2 * 0.5 * (0 + 1.2247)
        1.2247
        >>> kernel = quality_diversity_kernel(quality, emb)
        >>> round(torch.logdet(kernel[1:, 1:]).item(), 4)  # the same, from the kernel
        1.2247
    """
    fn = "quality_diversity_log_det"
    _check_pair(fn, quality, embedding)
    beta = theta_to_beta(check_theta(fn, theta))
    n = quality.shape[-1]
    if not isinstance(index, torch.Tensor) or index.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"{fn}: index must be an integer tensor [..., m]")
    if index.shape[:-1] != quality.shape[:-1]:
        raise ValueError(
            f"{fn}: index must have shape {(*quality.shape[:-1], 'm')}, got {tuple(index.shape)}"
        )
    if index.numel() and (index.min() < 0 or index.max() >= n):
        raise ValueError(f"{fn}: index entries must be in [0, N - 1] = [0, {n - 1}]")
    index = index.long()
    check_quality_scale(fn, "quality_scale", quality_scale)
    dtype = compute_dtype(embedding)
    r = scale_quality(quality.to(dtype), quality_scale)
    unit = normalize_embedding(embedding.to(dtype))
    sub = torch.gather(unit, -2, index.unsqueeze(-1).expand(*index.shape, unit.shape[-1]))
    sign, log_abs_det = torch.linalg.slogdet(sub @ sub.transpose(-2, -1))
    log_det_s = torch.where(sign > 0, log_abs_det, torch.full_like(log_abs_det, float("-inf")))
    return 2.0 * beta * torch.gather(r, -1, index).sum(-1) + log_det_s
