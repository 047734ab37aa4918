"""episode_returns: the returns of whole episodes, from RewardSum where present."""

from __future__ import annotations

import torch
from torchrl.envs import RewardSum, TransformedEnv

from torchrl_htse.envs import PointEnv
from torchrl_htse.population import episode_returns


def test_episode_returns_use_reward_sum_when_present():
    env = TransformedEnv(PointEnv((2, 3), seed=0), RewardSum())
    rollout = env.rollout(250, break_when_any_done=False)  # one full 200-step episode per env
    returns = episode_returns(rollout)
    ref = rollout["next", "reward"][..., :200, :].sum(dim=(-2, -1)).mean(-1)
    torch.testing.assert_close(returns, ref)
    # without RewardSum only the (incomplete) first episode exists: no finished whole episode
    assert torch.isnan(episode_returns(rollout.exclude(("next", "episode_reward")))).all()
