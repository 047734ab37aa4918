"""UniformDataPolicy: random actions over the action spec fill the dataset; nothing is learnt."""

from __future__ import annotations

import torch

from torchrl_htse.data import TrajectoryDataset, UniformDataPolicy
from torchrl_htse.envs import PointEnv


def test_uniform_actions_fill_the_dataset_with_windows_of_their_rollouts():
    torch.manual_seed(0)
    dataset = TrajectoryDataset(window=10, capacity=1000)
    policy = UniformDataPolicy(PointEnv(8, seed=0), dataset, rollout_steps=40)
    stats = [policy.step() for _ in range(2)]
    assert [s["frames"] for s in stats] == [320, 320]
    assert stats[1]["dataset_size"] == len(dataset) == sum(s["windows_added"] for s in stats) > 0
    actions = policy.last_rollout["action"]
    assert actions.abs().max() <= 1.0 and actions.std() > 0.5, "uniform over [-1, 1]: std 0.58"
    assert abs(actions.mean().item()) < 0.1
    window = dataset.sample(4)
    assert window["observation"].shape[-2:] == (11, 6) and "action" in window.keys()
