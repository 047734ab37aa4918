"""Helpers shared by several test files (imported as ``from helpers import ...``)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv


def collect_point_batch(actor: TensorDictModuleBase, num_agents: int, envs: int, steps: int) -> TensorDict:
    """One collected POINT batch ``[num_agents, envs, steps]`` from ``actor`` (loc/scale dropped)."""
    torch.manual_seed(0)
    collector = PopulationCollector(
        PointEnv((num_agents, envs), seed=0),
        actor,
        frames_per_batch=num_agents * envs * steps,
        total_frames=num_agents * envs * steps,
        eval_env=PointEnv((num_agents, 1)),
    )
    data = next(iter(collector))
    collector.shutdown()
    data.names = None
    return data.exclude("loc", "scale")
