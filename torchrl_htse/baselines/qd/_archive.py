"""QD-PPO's outcome archive and novelty: final positions of past episodes, k-nearest-neighbour novelty."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_htse._keys import DONE, MASK, NEXT, POSITION, REWARD
from torchrl_htse._validation import check_positive_int

__all__ = ["OutcomeArchive", "episode_outcomes", "knn_novelty", "outcome_novelty_reward", "rollout_outcomes"]


def _check_points(name: str, points: object, dim: int | None = None) -> torch.Tensor:
    if not isinstance(points, torch.Tensor) or points.ndim != 2:
        shape = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"{name} must have shape [B, D], got {shape}")
    if dim is not None and points.shape[1] != dim:
        raise ValueError(f"{name} must have D={dim} outcome coordinates, got {points.shape[1]}")
    if not torch.isfinite(points).all():
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return points


def knn_novelty(
    points: torch.Tensor, reference: torch.Tensor, *, k: int = 10, exclude_self: bool = False
) -> torch.Tensor:
    """Novelty of each point: its mean Euclidean distance to its ``k`` nearest points of ``reference``.

    The novelty score of novelty search, used by QD-RL (Cideron et al., 2020) on behaviour
    descriptors and described in the HTSE paper (section II) as "the mean of k-nearest neighbor
    distance ... in the outcome space": ``nov(b) = (1 / k) sum_{j in kNN(b)} ||b - b_j||``. With fewer
    than ``k`` reference points all of them are used; with none, the novelty is 0.

    Args:
        points: ``[B, D]`` outcomes to score.
        reference: ``[M, D]`` outcomes to compare against (e.g. the archive).

    Keyword Args:
        k: number of nearest neighbours, >= 1.
        exclude_self: the points are themselves in ``reference``: each point's nearest reference
            entry (its own copy, at distance 0) is left out.

    Returns:
        ``[B]``.

    Raises:
        ValueError: if the shapes do not fit, values are not finite or ``k < 1``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import knn_novelty
        >>> reference = torch.tensor([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]])
        >>> knn_novelty(torch.tensor([[0.0, 3.0]]), reference, k=2)  # (3 + sqrt(10)) / 2
        tensor([3.0811])
        >>> knn_novelty(reference, reference, k=1, exclude_self=True)  # nearest other point
        tensor([1., 1., 3.])
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    _check_points("points", points)
    _check_points("reference", reference, points.shape[1])
    skip = 1 if exclude_self else 0
    available = reference.shape[0] - skip
    if available < 1 or points.shape[0] == 0:
        return points.new_zeros(points.shape[0])
    return nearest_distances(points, reference, k + skip)[:, skip:].mean(1)


def nearest_distances(points: torch.Tensor, reference: torch.Tensor, k: int) -> torch.Tensor:
    """Each point's ``min(k, M)`` smallest Euclidean distances to ``reference`` ``[M, D]``, ascending.

    The distances behind :func:`knn_novelty`, each computed on its own pair of points (no matrix
    product), so that they are the same bits whatever else is in either batch: the k nearest of a
    union are the k nearest of the k nearest of each part (see :func:`merge_nearest`).

    Returns:
        ``[B, min(k, M)]`` (no columns when ``reference`` is empty).

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd._archive import nearest_distances
        >>> nearest_distances(torch.tensor([[0.0, 0.0]]), torch.tensor([[0.0, 3.0], [1.0, 0.0], [4.0, 0.0]]), 2)
        tensor([[1., 3.]])
    """
    take = min(k, reference.shape[0])
    if take == 0 or points.shape[0] == 0:
        return points.new_zeros(points.shape[0], take)
    distances = torch.cdist(points, reference.to(points.dtype), compute_mode="donot_use_mm_for_euclid_dist")
    return distances.topk(take, dim=1, largest=False).values


def merge_nearest(nearest: torch.Tensor, more: torch.Tensor, k: int) -> torch.Tensor:
    """The ``k`` smallest of two rows of ascending nearest distances ``[B, *]`` each, ascending.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd._archive import merge_nearest
        >>> merge_nearest(torch.tensor([[1.0, 4.0]]), torch.tensor([[2.0, 5.0]]), 3)
        tensor([[1., 2., 4.]])
    """
    both = torch.cat([nearest, more], dim=1)
    if both.shape[1] == 0:
        return both
    return both.topk(min(k, both.shape[1]), dim=1, largest=False).values


class OutcomeArchive:
    """The outcomes (final positions) of past episodes, against which novelty is measured (QD-RL).

    Outcomes are appended in order; with a ``capacity`` the oldest are dropped first.

    Args:
        outcome_dim: size D of an outcome (2 for an xy position).

    Keyword Args:
        k: neighbours averaged by :meth:`novelty` (default 10, as in novelty search).
        capacity: the most outcomes kept; ``None`` keeps all.

    Raises:
        ValueError: for a bad argument, or outcomes of the wrong shape.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import OutcomeArchive
        >>> archive = OutcomeArchive(2, k=2)
        >>> archive.add(torch.tensor([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]]))
        >>> len(archive), archive.novelty(torch.tensor([[0.0, 3.0]]))
        (3, tensor([3.0811]))
    """

    def __init__(self, outcome_dim: int = 2, *, k: int = 10, capacity: int | None = None) -> None:
        check_positive_int("outcome_dim", outcome_dim)
        check_positive_int("k", k)
        check_positive_int("capacity", capacity, allow_none=True)
        self.outcome_dim = outcome_dim
        self.k = k
        self.capacity = capacity
        self._outcomes = torch.zeros(0, outcome_dim)
        # renewed whenever rows are dropped or replaced: a mark taken before then no longer says which rows are new
        self._token = object()

    def __len__(self) -> int:
        return self._outcomes.shape[0]

    @property
    def outcomes(self) -> torch.Tensor:
        """The stored outcomes, ``[M, D]``, oldest first."""
        return self._outcomes

    def add(self, outcomes: torch.Tensor) -> None:
        """Appends ``outcomes`` ``[B, D]`` (detached, float32, on the CPU)."""
        _check_points("outcomes", outcomes, self.outcome_dim)
        self._outcomes = torch.cat([self._outcomes, outcomes.detach().to("cpu", torch.float32)])
        if self.capacity is not None and len(self) > self.capacity:
            self._outcomes = self._outcomes[-self.capacity :].clone()
            self._token = object()

    def mark(self) -> tuple[object, int]:
        """Where the archive stands now, for :meth:`added_since`."""
        return self._token, len(self)

    def added_since(self, mark: tuple[object, int]) -> torch.Tensor | None:
        """The outcomes appended since :meth:`mark` gave ``mark``, ``[B, D]``; None if rows were dropped
        (``capacity``) or loaded since, or ``mark`` is another archive's.

        Examples:
            >>> import torch
            >>> from torchrl_htse.baselines.qd import OutcomeArchive
            >>> archive = OutcomeArchive(2, capacity=3)
            >>> archive.add(torch.zeros(2, 2))
            >>> mark = archive.mark()
            >>> archive.add(torch.ones(1, 2))
            >>> archive.added_since(mark)
            tensor([[1., 1.]])
            >>> archive.add(torch.ones(1, 2))  # over capacity: the oldest row is dropped
            >>> archive.added_since(mark) is None
            True
        """
        token, size = mark
        if token is not self._token or size > len(self):
            return None
        return self._outcomes[size:]

    def novelty(
        self, outcomes: torch.Tensor, *, k: int | None = None, exclude_self: bool = False
    ) -> torch.Tensor:
        """:func:`knn_novelty` of ``outcomes`` ``[B, D]`` against the archive (``k`` defaults to :attr:`k`)."""
        outcomes = _check_points("outcomes", outcomes, self.outcome_dim)
        return knn_novelty(
            outcomes.detach().to("cpu", torch.float32), self._outcomes, k=self.k if k is None else k,
            exclude_self=exclude_self,
        ).to(outcomes.device)  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        return {"outcomes": self._outcomes.clone(), "k": self.k, "capacity": self.capacity}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        outcomes = _check_points("state['outcomes']", state["outcomes"], self.outcome_dim)
        self._outcomes = outcomes.to("cpu", torch.float32).clone()
        self._token = object()


def episode_outcomes(
    data: TensorDictBase, *, position_key: NestedKey = (NEXT, POSITION), done_key: NestedKey = (NEXT, DONE)
) -> tuple[torch.Tensor, torch.Tensor]:
    """The outcomes of the episodes that end in a collected batch: the positions at their last step.

    Args:
        data: a batch ``[N, ..., T]``; ``position_key`` holds ``[..., D]`` positions after each step
            (the final position of an episode is the ``("next", "position")`` of its done step).

    Keyword Args:
        position_key, done_key: where to read the entries.

    Returns:
        ``(outcomes [K, D], mask)``, ``mask`` the boolean ``data.batch_size`` of the done steps (the
        outcomes are in the order of ``data[mask]``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.baselines.qd import episode_outcomes
        >>> done = torch.tensor([[[False, True, False]], [[False, False, True]]]).unsqueeze(-1)  # [2, 1, 3, 1]
        >>> position = torch.arange(12.0).reshape(2, 1, 3, 2)
        >>> data = TensorDict({"next": {"done": done, "position": position}}, batch_size=[2, 1, 3])
        >>> episode_outcomes(data)[0]
        tensor([[ 2.,  3.],
                [10., 11.]])
    """
    position = data.get(position_key)
    done = data.get(done_key)
    if done.shape == (*data.batch_size, 1):
        done = done.squeeze(-1)
    if done.shape != data.batch_size or position.shape[:-1] != data.batch_size:
        raise ValueError(
            f"data: entries {done_key} and {position_key} must be per step ([..., 1] and [..., D]) for "
            f"batch_size={list(data.batch_size)}, got {list(done.shape)} and {list(position.shape)}"
        )
    mask = done.bool()
    return position[mask], mask


def outcome_novelty_reward(
    data: TensorDictBase,
    archive: OutcomeArchive,
    *,
    update_archive: bool = True,
    position_key: NestedKey = (NEXT, POSITION),
    done_key: NestedKey = (NEXT, DONE),
    reward_key: NestedKey = (NEXT, REWARD),
) -> torch.Tensor:
    """QD-PPO's novelty reward: the novelty of each episode's outcome, given at the episode's last step.

    The reward is sparse, like the outcome it scores: 0 at every step but the done steps, which get
    the :func:`knn_novelty` of the episode's final position against the archive. With
    ``update_archive`` (the default) the batch's outcomes are first added to the archive and each is
    scored against everything else there, the other new outcomes included (itself excluded), so the
    first batch is already rewarded for spreading out; otherwise they are scored against the archive
    as it is.

    For the diversity half of a QD-PPO population, replace the task reward before the PPO update::

        novelty = outcome_novelty_reward(data, archive)  # all agents' outcomes join the archive
        diverse = (critic.groups == 1).view(-1, *[1] * (novelty.dim() - 1))
        data["next", "reward"] = torch.where(diverse, novelty, data["next", "reward"])

    Args:
        data: a collected batch ``[N, ..., T]``.
        archive: the outcome archive.

    Keyword Args:
        update_archive: add the batch's outcomes to the archive first.
        position_key, done_key: where the positions and done flags are.
        reward_key: the reward entry whose shape the result takes.

    Returns:
        A tensor of the shape of ``data[reward_key]``.

    Raises:
        ValueError: if ``archive`` is not an :class:`OutcomeArchive`, the entries are not per step, or
            the archive's capacity is below the batch's number of outcomes (with ``update_archive``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.baselines.qd import OutcomeArchive, outcome_novelty_reward
        >>> done = torch.zeros(2, 1, 3, 1, dtype=torch.bool)
        >>> done[:, :, -1] = True  # each agent ends one episode at t = 2
        >>> position = torch.zeros(2, 1, 3, 2)
        >>> position[1, :, -1] = torch.tensor([3.0, 4.0])
        >>> data = TensorDict({"next": {"done": done, "position": position, "reward": torch.zeros(2, 1, 3, 1)}},
        ...                   batch_size=[2, 1, 3])
        >>> outcome_novelty_reward(data, OutcomeArchive(2, k=1)).squeeze(-1)  # 5 apart
        tensor([[[0., 0., 5.]],
        <BLANKLINE>
                [[0., 0., 5.]]])
    """
    if not isinstance(archive, OutcomeArchive):
        raise ValueError(f"archive: expected an OutcomeArchive, got {type(archive).__name__}")
    reward = data.get(reward_key)
    outcomes, mask = episode_outcomes(data, position_key=position_key, done_key=done_key)
    if update_archive and archive.capacity is not None and outcomes.shape[0] > archive.capacity:
        raise ValueError(
            f"archive: its capacity {archive.capacity} is below the {outcomes.shape[0]} outcomes of this "
            "batch; the batch could not be scored against itself"
        )
    if update_archive:
        archive.add(outcomes)
    novelty = archive.novelty(outcomes, exclude_self=update_archive)
    out = torch.zeros(data.batch_size, dtype=reward.dtype, device=reward.device)
    out[mask] = novelty.to(reward.dtype)
    return out.reshape(reward.shape)


def rollout_outcomes(
    rollout: TensorDictBase, *, position_key: NestedKey = (NEXT, POSITION), mask_key: NestedKey = MASK
) -> torch.Tensor:
    """The outcome of each trajectory of an evaluation rollout ``[N, E, T]``: its last valid position.

    The last valid step is the last one marked in ``mask_key`` (as written by
    :meth:`~torchrl_htse.collectors.PopulationCollector.evaluate`; every step if absent). This is
    the outcome an agent is selected on in QD-PPO (with the rollout's return, see
    :func:`~torchrl_htse.population.rollout_returns`).

    Returns:
        ``[N, E, D]``.

    Raises:
        ValueError: if the positions are not ``[N, E, T, D]`` or a trajectory has no valid step.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.baselines.qd import rollout_outcomes
        >>> position = torch.arange(10.0).reshape(1, 1, 5, 2)
        >>> mask = (torch.arange(5) < 3).reshape(1, 1, 5)  # the episode ended at t = 2
        >>> rollout = TensorDict({"next": {"position": position}, "collector": {"mask": mask}}, batch_size=[1, 1, 5])
        >>> rollout_outcomes(rollout)
        tensor([[[4., 5.]]])
    """
    position = rollout.get(position_key)
    if position.ndim != rollout.batch_dims + 1 or position.shape[:-1] != rollout.batch_size:
        raise ValueError(
            f"rollout: entry {position_key} has shape {list(position.shape)}, expected "
            f"{list(rollout.batch_size)} + [D]"
        )
    if mask_key in rollout.keys(include_nested=True):
        mask = rollout.get(mask_key).reshape(rollout.batch_size).bool()
    else:
        mask = torch.ones(rollout.batch_size, dtype=torch.bool, device=position.device)
    steps = mask.sum(-1)
    if (steps == 0).any():
        raise ValueError("rollout: a trajectory has no valid step in its mask")
    last = (steps - 1).unsqueeze(-1).unsqueeze(-1).expand(*steps.shape, 1, position.shape[-1])
    return position.gather(-2, last).squeeze(-2)
