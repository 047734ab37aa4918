"""Factories shared by the population recipes: task environments and a PPO population around given actor nets."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.modules import MLP, ValueOperator

from torchrl_htse.collectors import PopulationCollector, PopulationModule, make_population_actor
from torchrl_htse.envs import MazeEnv, NavigationEnv, PointEnv
from torchrl_htse.population import PopulationPPO

from ._config import TASKS, PopulationConfig

_TASK_ENVS: dict[str, type[NavigationEnv]] = {"point": PointEnv, "maze": MazeEnv}


def make_task_env(task: str, num_envs: int | tuple[int, ...], seed: int | None = None) -> NavigationEnv:
    """The batched environment of ``task`` (``"point"`` or ``"maze"``).

    Examples:
        >>> make_task_env("maze", (2, 3), seed=0).batch_size
        torch.Size([2, 3])
    """
    if task not in _TASK_ENVS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    return _TASK_ENVS[task](num_envs, seed=seed)


@dataclass
class Population:
    """The pieces of a PPO population: sampling actor, critics, collector and learner."""

    actor: TensorDictModuleBase
    critic: PopulationModule
    collector: PopulationCollector
    ppo: PopulationPPO

    def state_dict(self) -> dict:
        """Actor and critic parameters of every agent, and the optimiser state, for checkpoints."""
        return {"ppo": self.ppo.state_dict(), "optimizer": self.ppo.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.ppo.load_state_dict(state["ppo"])
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        self.collector.update_policy_weights_()


def make_critics(num_agents: int, observation_dim: int, num_cells: Sequence[int] = (64, 64)) -> PopulationModule:
    """N value networks (MLP, ``observation -> state_value``) stacked for one vmapped call."""
    return PopulationModule(
        [
            ValueOperator(MLP(in_features=observation_dim, out_features=1, num_cells=list(num_cells)), ["observation"])
            for _ in range(num_agents)
        ]
    )


def make_population(cfg: PopulationConfig, nets: Sequence[TensorDictModuleBase]) -> Population:
    """A population of ``len(nets)`` PPO agents on ``cfg.env``, one loc/scale network each.

    Collection runs on ``[N, E]`` environments seeded from ``cfg.seed``; deterministic evaluation runs on
    its own ``[N, 1]`` environment seeded from ``cfg.seed + 1``.
    """
    n = len(nets)
    if n != cfg.num_agents:
        raise ValueError(f"nets must hold num_agents = {cfg.num_agents} networks, got {n}")
    env = make_task_env(cfg.env, (n, cfg.envs_per_agent), seed=cfg.seed)
    actor = make_population_actor(nets, env.action_spec_unbatched)
    critic = make_critics(n, env.observation_spec["observation"].shape[-1])
    ppo = PopulationPPO(
        actor,
        critic,
        lr=cfg.lr,
        minibatch_size=cfg.minibatch_size,
        num_epochs=cfg.ppo_epochs,
        gamma=cfg.gamma,
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    collector = PopulationCollector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_iteration,
        eval_env=partial(make_task_env, cfg.env, (n, 1), cfg.seed + 1),
    )
    return Population(actor=actor, critic=critic, collector=collector, ppo=ppo)
