"""Per-agent statistics of a collected population batch ``[N, ..., T]``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import DONE, MASK, NEXT, REWARD

__all__ = ["episode_returns", "rollout_returns"]


@torch.no_grad()
def episode_returns(
    data: TensorDictBase,
    *,
    reward_key=(NEXT, REWARD),
    done_key=(NEXT, DONE),
    episode_reward_key=(NEXT, "episode_reward"),
) -> torch.Tensor:
    """Mean undiscounted return of the episodes that end in ``data``, per agent.

    With an ``("next", "episode_reward")`` entry (TorchRL's ``RewardSum`` transform) the running
    sums it holds at the done steps are used, so episodes that began in an earlier batch count in
    full. Without it only episodes that both start and end inside the batch can be summed: the
    first, possibly truncated, segment of every environment's row is skipped.

    Args:
        data: a batch of shape ``[N, ..., T]`` (time last).

    Keyword Args:
        reward_key, done_key, episode_reward_key: where to read the entries.

    Returns:
        A tensor of shape ``[N]``; NaN for an agent with no finished episode in ``data``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> reward = torch.ones(2, 1, 6, 1)  # 2 agents, 1 env, 6 steps
        >>> done = torch.zeros(2, 1, 6, 1, dtype=torch.bool)
        >>> done[:, :, [1, 4]] = True  # episodes end at t = 1 and t = 4
        >>> data = TensorDict({"next": {"reward": reward, "done": done}}, batch_size=[2, 1, 6])
        >>> episode_returns(data).tolist()  # only t = 2..4 is a whole episode
        [3.0, 3.0]
    """
    if data.batch_dims < 2:
        raise ValueError(
            f"data: expected a batch of shape [N, ..., T], got batch_size={list(data.batch_size)}."
        )

    def read(key) -> torch.Tensor:
        value = data.get(key)
        if value.shape != (*data.batch_size, 1) and value.shape != data.batch_size:
            raise ValueError(f"data: entry {key} has shape {list(value.shape)}, expected [..., 1] per step.")
        return value.reshape(data.batch_size[0], -1, data.batch_size[-1])  # [N, B, T]

    done = read(done_key)
    if episode_reward_key in data.keys(include_nested=True):
        totals = read(episode_reward_key).to(torch.float64)
        finished = done
    else:
        reward = read(reward_key).to(torch.float64)
        # segment id along time: number of dones strictly before t
        started = torch.cumsum(done.long(), dim=-1) - done.long()
        whole = started > 0  # the step belongs to an episode that started inside the batch
        segment_sum = torch.zeros_like(reward)
        running = torch.zeros_like(reward[..., 0])
        for t in range(reward.shape[-1]):
            running = running + reward[..., t]
            segment_sum[..., t] = running
            running = torch.where(done[..., t], torch.zeros_like(running), running)
        totals = segment_sum
        finished = done & whole
    count = finished.sum(dim=(1, 2))
    total = torch.where(finished, totals, torch.zeros_like(totals)).sum(dim=(1, 2))
    out = total / count.clamp(min=1)
    out[count == 0] = float("nan")
    return out.to(torch.float32)


@torch.no_grad()
def rollout_returns(rollout: TensorDictBase, *, reward_key=(NEXT, REWARD), mask_key=MASK) -> torch.Tensor:
    """Undiscounted return of each trajectory of an evaluation rollout ``[N, E, T]``.

    Sums the rewards over the valid steps (``mask_key``, as written by
    :meth:`~torchrl_htse.collectors.PopulationCollector.evaluate`; every step if absent).

    Returns:
        A tensor of shape ``[N, E]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mask = (torch.arange(5) < 3).expand(2, 1, 5)  # the first 3 steps are valid
        >>> rollout = TensorDict(
        ...     {"next": {"reward": torch.ones(2, 1, 5, 1)}, "collector": {"mask": mask}}, batch_size=[2, 1, 5]
        ... )
        >>> rollout_returns(rollout).tolist()
        [[3.0], [3.0]]
    """
    reward = rollout.get(reward_key)
    if reward.shape == (*rollout.batch_size, 1):
        reward = reward.squeeze(-1)
    if reward.shape != rollout.batch_size:
        raise ValueError(
            f"rollout: entry {reward_key} has shape {list(reward.shape)}, expected [..., 1] per step."
        )
    if mask_key in rollout.keys(include_nested=True):
        reward = torch.where(rollout.get(mask_key), reward, torch.zeros_like(reward))
    return reward.sum(-1)
