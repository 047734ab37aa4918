"""The terms of the trajectory embedding objective as plain tensor functions (paper section III-A)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from torchrl_htse._validation import check_positive

__all__ = [
    "behavior_cloning_loss",
    "gaussian_reconstruction_loss",
    "kl_to_standard_normal",
    "trajectory_contrastive_loss",
    "trajectory_distance",
]

# Largest number of [T_chunk, N, M] distances held at once by the pairwise path.
_PAIRWISE_CHUNK_ELEMENTS = 1 << 24


def _check_tensor(name: str, value: object) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    return value


def trajectory_distance(a: torch.Tensor, b: torch.Tensor, *, pairwise: bool = False) -> torch.Tensor:
    """Distance between trajectories: the sum over time of the Euclidean distance between their positions.

    This is the paper's trajectory distance ("the sum of point location distance along the trajectories"),
    used to pick positives and negatives in Eq. (2) and as the novelty reward of the data policy.

    Args:
        a: positions ``[..., T, P]``; with ``pairwise=True``, ``[N, T, P]``.
        b: positions ``[..., T, P]`` (broadcast against ``a``); with ``pairwise=True``, ``[M, T, P]``.

    Keyword Args:
        pairwise: return the ``[N, M]`` matrix of distances between every trajectory of ``a`` and every one of
            ``b``. It is computed with ``torch.cdist`` time step by time step (in chunks), so memory stays
            ``O(N M)`` per chunk instead of the ``O(N M T P)`` of broadcasting.

    Returns:
        ``[...]`` (broadcast shape of the leading dimensions), or ``[N, M]`` with ``pairwise=True``.

    Raises:
        ValueError: if the shapes do not fit (fewer than 2 dimensions, different ``T`` or ``P``, or not 3-D
            with ``pairwise=True``).

    Examples:
        >>> import torch
        >>> from torchrl_htse.objectives import trajectory_distance
        >>> a = torch.zeros(3, 2)                          # T=3 steps at the origin
        >>> b = torch.tensor([[3.0, 4.0], [0.0, 1.0], [0.0, 0.0]])
        >>> trajectory_distance(a, b)                      # 5 + 1 + 0
        tensor(6.)
        >>> trajectory_distance(torch.randn(4, 51, 2), torch.randn(7, 51, 2), pairwise=True).shape
        torch.Size([4, 7])
    """
    _check_tensor("a", a)
    _check_tensor("b", b)
    if a.ndim < 2:
        raise ValueError(f"a must have shape [..., T, P], got {tuple(a.shape)}")
    if b.ndim < 2:
        raise ValueError(f"b must have shape [..., T, P], got {tuple(b.shape)}")
    if b.shape[-2] != a.shape[-2]:
        raise ValueError(f"b has T={b.shape[-2]} time steps but a has T={a.shape[-2]}: they must be equal")
    if b.shape[-1] != a.shape[-1]:
        raise ValueError(
            f"b has P={b.shape[-1]} position coordinates but a has P={a.shape[-1]}: they must be equal"
        )
    if not pairwise:
        return torch.linalg.vector_norm(a - b, dim=-1).sum(-1)
    if a.ndim != 3:
        raise ValueError(f"with pairwise=True, a must have shape [N, T, P], got {tuple(a.shape)}")
    if b.ndim != 3:
        raise ValueError(f"with pairwise=True, b must have shape [M, T, P], got {tuple(b.shape)}")
    a_t, b_t = a.transpose(0, 1), b.transpose(0, 1)  # [T, N, P], [T, M, P]
    steps = a_t.shape[0]
    chunk = max(1, _PAIRWISE_CHUNK_ELEMENTS // max(1, a.shape[0] * b.shape[0]))
    total = a.new_zeros(a.shape[0], b.shape[0])
    for start in range(0, steps, chunk):
        # The matmul path of cdist loses precision for near-identical points; distances near 0 matter here.
        step_distances = torch.cdist(
            a_t[start : start + chunk],
            b_t[start : start + chunk],
            compute_mode="donot_use_mm_for_euclid_dist",
        )
        total = total + step_distances.sum(0)
    return total


def trajectory_contrastive_loss(
    embeddings: torch.Tensor, distances: torch.Tensor, *, temperature: float = 0.07
) -> torch.Tensor:
    """Contrastive loss of the trajectory embeddings, Eq. (2), averaged over the batch's anchors.

    For each anchor ``tau_i`` the other ``B - 1`` trajectories are sorted by ``distances[i]`` (ascending):
    the first is the positive ``tau_p``, the last ``(B - 1) // 2`` (the farther half) are the negatives
    ``T_n``; trajectories in between take no part. With ``sim`` the cosine similarity of the embeddings,

    ``l_i = -log( exp(sim(z_i, z_p) / lambda) / (exp(sim(z_i, z_p) / lambda) + sum_n exp(sim(z_i, z_n) / lambda)) )``.

    **lambda is read as a temperature, dividing the similarity** (as in SimCLR, whose temperature 0.07 this is).
    The paper writes ``e^{lambda sim}``; taken literally, with lambda = 0.07 and ``sim`` in ``[-1, 1]`` every
    logit would lie in ``[-0.07, 0.07]``, the softmax would be nearly uniform whatever the embedding, the loss
    would stay close to ``log(1 + |T_n|)`` and its gradient would be scaled down by 0.07: the constraint would
    do next to nothing. Dividing by 0.07 spreads the logits over ``[-14.3, 14.3]`` as SimCLR intends.

    Ties in ``distances`` are broken by batch order. ``distances`` is treated as data (no gradient).

    Args:
        embeddings: ``[B, d]`` trajectory embeddings q_phi(tau) (the posterior means), ``B >= 3``.
        distances: ``[B, B]`` trajectory distances (e.g. ``trajectory_distance(pos, pos, pairwise=True)``).

    Keyword Args:
        temperature: lambda of Eq. (2), > 0 (paper: 0.07).

    Returns:
        The mean of ``l_i`` over the ``B`` anchors, a scalar.

    Raises:
        ValueError: if ``B < 3`` (no negative would be left), ``distances`` is not ``[B, B]`` or contains
            NaN, or ``temperature <= 0``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.objectives import trajectory_contrastive_loss
        >>> z = torch.tensor([[1.0, 0.0], [1.0, 0.1], [-1.0, 0.0], [-1.0, -0.1]])
        >>> d = torch.tensor([[0.0, 1, 9, 9], [1, 0, 9, 9], [9, 9, 0, 1], [9, 9, 1, 0]])
        >>> trajectory_contrastive_loss(z, d) < trajectory_contrastive_loss(z[[0, 2, 1, 3]], d)
        tensor(True)
    """
    _check_tensor("embeddings", embeddings)
    _check_tensor("distances", distances)
    check_positive("temperature", temperature)
    if embeddings.ndim != 2:
        raise ValueError(f"embeddings must have shape [B, d], got {tuple(embeddings.shape)}")
    batch = embeddings.shape[0]
    if batch < 3:
        raise ValueError(
            f"embeddings must hold at least 3 trajectories (one anchor, one positive, one negative), got B={batch}"
        )
    if distances.shape != (batch, batch):
        raise ValueError(f"distances must have shape [B, B] = {(batch, batch)}, got {tuple(distances.shape)}")
    if torch.isnan(distances).any():
        raise ValueError("distances must not contain NaN")
    unit = F.normalize(embeddings, dim=-1)
    logits = unit @ unit.transpose(0, 1) / temperature
    others = distances.detach().clone()
    others.fill_diagonal_(float("inf"))  # the anchor sorts last and is never picked
    order = torch.sort(others, dim=1, stable=True).indices
    num_others = batch - 1
    num_negatives = num_others // 2
    positive = logits.gather(1, order[:, :1])
    negatives = logits.gather(1, order[:, num_others - num_negatives : num_others])
    per_anchor = torch.logsumexp(torch.cat([positive, negatives], dim=1), dim=1) - positive.squeeze(1)
    return per_anchor.mean()


def behavior_cloning_loss(
    predicted_action: torch.Tensor, action: torch.Tensor, *, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Behaviour-cloning loss of the z-aligned policy, Eq. (3): ``1/2 (pi_psi(s, z) - a)^2``.

    Summed over the action dimensions, averaged over all ``(s, a)`` pairs; with ``weight``, the weighted sum
    over the pairs instead (e.g. :class:`~torchrl_htse.population.TrajectoryHold`'s per-agent weights).

    Args:
        predicted_action: ``pi_psi(s, z)``, ``[..., A]`` (the actor's deterministic action in
            :class:`~torchrl_htse.objectives.TrajectoryEmbeddingLoss`).
        action: the dataset actions, same shape.

    Keyword Args:
        weight: ``[...]``, one weight per pair.

    Returns:
        A scalar.

    Examples:
        >>> import torch
        >>> from torchrl_htse.objectives import behavior_cloning_loss
        >>> behavior_cloning_loss(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 0.0]]))
        tensor(0.5000)
        >>> behavior_cloning_loss(torch.ones(2, 1), torch.zeros(2, 1), weight=torch.tensor([1.0, 3.0]))
        tensor(2.)
    """
    _check_tensor("predicted_action", predicted_action)
    _check_tensor("action", action)
    if predicted_action.shape != action.shape or action.ndim < 1:
        raise ValueError(
            f"action must have the shape of predicted_action {tuple(predicted_action.shape)}, got {tuple(action.shape)}"
        )
    per_pair = 0.5 * (predicted_action - action).pow(2).sum(-1)
    if weight is None:
        return per_pair.mean()
    if not isinstance(weight, torch.Tensor) or weight.shape != per_pair.shape:
        shape = tuple(weight.shape) if isinstance(weight, torch.Tensor) else type(weight).__name__
        raise ValueError(f"weight must have shape {tuple(per_pair.shape)} (one per pair), got {shape}")
    return (weight * per_pair).sum()


def kl_to_standard_normal(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``KL(N(loc, diag(scale^2)) || N(0, I))``, the KL term of the ELBO, summed over the last dimension.

    Examples:
        >>> import torch
        >>> from torchrl_htse.objectives import kl_to_standard_normal
        >>> kl_to_standard_normal(torch.zeros(3, 8), torch.ones(3, 8))
        tensor([0., 0., 0.])
    """
    _check_tensor("loc", loc)
    _check_tensor("scale", scale)
    if loc.shape != scale.shape:
        raise ValueError(f"scale must have the shape of loc {tuple(loc.shape)}, got {tuple(scale.shape)}")
    variance = scale.pow(2)
    return 0.5 * (loc.pow(2) + variance - 1.0 - torch.log(variance)).sum(-1)


def gaussian_reconstruction_loss(reconstruction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``-log p_theta(tau | z)`` for a unit-variance Gaussian decoder, up to a constant: the ELBO's reconstruction term.

    ``1/2 sum_t sum_f (s_hat_{t,f} - s_{t,f})^2`` over the last two dimensions (time, features).

    Examples:
        >>> import torch
        >>> from torchrl_htse.objectives import gaussian_reconstruction_loss
        >>> gaussian_reconstruction_loss(torch.ones(2, 50, 6), torch.zeros(2, 50, 6))
        tensor([150., 150.])
    """
    _check_tensor("reconstruction", reconstruction)
    _check_tensor("target", target)
    if reconstruction.shape != target.shape or target.ndim < 2:
        raise ValueError(
            f"target must have the shape [..., T, F] of reconstruction {tuple(reconstruction.shape)}, "
            f"got {tuple(target.shape)}"
        )
    return 0.5 * (reconstruction - target).pow(2).sum((-2, -1))
