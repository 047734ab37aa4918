"""The trajectory data the embedding model learns from.

* :class:`TrajectoryDataset`: windows ``s_0..s_T`` of collected episodes in a TorchRL replay buffer
  (in memory, or memory-mapped under a path and saved there);
* :func:`trajectory_windows`: cuts rollouts into windows that lie inside one episode;
* :func:`trajectory_novelty`: distance of new trajectories to the dataset, the data policy's reward;
* :class:`NoveltySearchPolicy`: the novelty-seeking PPO data policy that fills the dataset;
* :class:`UniformDataPolicy`: uniformly random actions instead (an ablation).
"""

from __future__ import annotations

from torchrl_htse.data._dataset import TrajectoryDataset
from torchrl_htse.data._novelty import trajectory_novelty
from torchrl_htse.data._novelty_policy import NoveltySearchPolicy
from torchrl_htse.data._uniform_policy import UniformDataPolicy
from torchrl_htse.data._windows import trajectory_windows

__all__ = [
    "NoveltySearchPolicy",
    "TrajectoryDataset",
    "UniformDataPolicy",
    "trajectory_novelty",
    "trajectory_windows",
]
