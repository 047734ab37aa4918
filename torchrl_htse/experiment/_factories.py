"""A PPO population on a task, as every recipe builds it: policies, critics, collector and learner."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs import EnvBase, RewardSum
from torchrl.modules import MLP, ValueOperator

from torchrl_htse._validation import check_default_device
from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.modules import PopulationModule, make_population_actor, normal_param_extractor
from torchrl_htse.population import PopulationPPO
from torchrl_htse.tasks import Task

from ._config import PopulationConfig


@dataclass
class Population:
    """The pieces of a PPO population: sampling actor, critics, collector and learner.

    :meth:`state_dict` holds everything a resume needs of them: every agent's actor and critic, the
    optimisers (the shared critics' too), the minibatch generator and the collector (with the simulation
    mid-episode where the task can snapshot it), so a resumed run goes on exactly as an unbroken one.
    """

    actor: TensorDictModuleBase
    critic: TensorDictModuleBase
    collector: PopulationCollector
    ppo: PopulationPPO

    def state_dict(self) -> dict:
        state = {"ppo": self.ppo.state_dict(), "optimizer": self.ppo.optimizer.state_dict()}
        if self.ppo.critic_optimizer is not None:
            state["critic_optimizer"] = self.ppo.critic_optimizer.state_dict()
        if self.ppo.generator is not None:
            state["minibatch_generator"] = self.ppo.generator.get_state()
        state["collector"] = self.collector.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.ppo.load_state_dict(state["ppo"])
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        if self.ppo.critic_optimizer is not None:
            self.ppo.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.ppo.generator is not None and "minibatch_generator" in state:
            self.ppo.generator.set_state(state["minibatch_generator"])
        if "collector" in state:
            self.collector.load_state_dict(state["collector"])
        self.collector.update_policy_weights_()


def make_critics(
    num_agents: int, observation_dim: int, num_cells: Sequence[int] = (64, 64)
) -> PopulationModule:
    """N value networks (MLP, ``observation -> state_value``) stacked for one vmapped call."""
    return PopulationModule(
        [
            ValueOperator(
                MLP(in_features=observation_dim, out_features=1, num_cells=list(num_cells)), ["observation"]
            )
            for _ in range(num_agents)
        ]
    )


def make_policy_nets(
    cfg: PopulationConfig, *, num_cells: Sequence[int] = (64, 64), activation_class: type[nn.Module] = nn.Tanh
) -> list[TensorDictModule]:
    """``cfg.num_agents`` freshly initialised ``observation -> (loc, scale)`` networks for ``cfg.task``.

    The architecture of HTSE's z-aligned policy without the code ``z`` (MLP ``num_cells`` with
    ``activation_class``, then :class:`~tensordict.nn.NormalParamExtractor`); each network draws its own
    initial weights from torch's global generator.

    Args:
        cfg: the population settings (``env`` and ``num_agents`` are read).

    Keyword Args:
        num_cells: hidden layer widths.
        activation_class: activation between the hidden layers.

    Raises:
        ValueError: if ``num_cells`` is not a sequence of positive ints.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.experiment import PopulationConfig, make_policy_nets
        >>> nets = make_policy_nets(PopulationConfig(num_agents=3))
        >>> out = nets[0](TensorDict(observation=torch.zeros(5, 6), batch_size=[5]))
        >>> len(nets), out["loc"].shape, bool((out["scale"] > 0).all())
        (3, torch.Size([5, 2]), True)
    """
    if isinstance(num_cells, int) or not all(
        isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in num_cells
    ):
        raise ValueError(f"num_cells must be a sequence of positive ints, got {num_cells!r}")
    dims = cfg.task.dims()
    return [
        TensorDictModule(
            nn.Sequential(
                MLP(
                    in_features=dims["observation"],
                    out_features=2 * dims["action"],
                    num_cells=list(num_cells),
                    activation_class=activation_class,
                ),
                normal_param_extractor(cfg.max_action_scale),
            ),
            in_keys=["observation"],
            out_keys=["loc", "scale"],
        )
        for _ in range(cfg.num_agents)
    ]


def collecting_env(task: Task, batch_shape: tuple[int, ...], seed: int) -> EnvBase:
    """The task's collecting environment: its env with a :class:`~torchrl.envs.RewardSum`, so that episodes
    begun in an earlier batch count in full in the learner's ``return`` statistic (picklable for workers)."""
    return task.build(batch_shape, seed=seed).append_transform(RewardSum())


def ppo_settings(cfg: PopulationConfig) -> dict[str, Any]:
    """:class:`~torchrl_htse.population.PopulationPPO`'s settings from a config: learning rate, minibatch,
    epochs, gamma, GAE lambda, and a minibatch generator seeded with ``cfg.seed``.

    Examples:
        >>> ppo_settings(PopulationConfig(gae_lambda=1.0))["lmbda"]
        1.0
    """
    return {
        "lr": cfg.lr,
        "minibatch_size": cfg.minibatch_size,
        "num_epochs": cfg.ppo_epochs,
        "gamma": cfg.gamma,
        "lmbda": cfg.gae_lambda,
        "generator": torch.Generator().manual_seed(cfg.seed),
    }


def make_population(
    cfg: PopulationConfig,
    nets: Sequence[TensorDictModuleBase] | None = None,
    *,
    critic: TensorDictModuleBase | None = None,
    extra_loss: Callable[[TensorDictModuleBase], Callable] | None = None,
) -> Population:
    """A population of ``cfg.num_agents`` PPO agents on ``cfg.task``, one loc/scale network each.

    Collection runs on ``[N, E]`` environments seeded from ``cfg.seed`` (with TorchRL's ``RewardSum``, so
    ``ppo.update``'s ``return`` counts whole episodes across batches); deterministic evaluation runs on its
    own ``[N, 1]`` environment seeded from ``cfg.seed + 1``, for the task's ``max_steps`` (in a worker process
    where the task's simulator runs once per process: collection keeps this process's simulation, and
    evaluation, a few short rollouts per interval, pays the inter-process step).

    Args:
        cfg: the population settings (``lr``, ``minibatch_size``, ``ppo_epochs``, ``gamma``, ``gae_lambda``, seed).
        nets: the agents' ``loc``/``scale`` networks (HTSE: clones of the z-aligned policy); default
            :func:`make_policy_nets`, fresh agents as the baselines start from.

    Keyword Args:
        critic: the value networks, e.g. a :class:`~torchrl_htse.population.SharedCritic`; default one
            critic per agent (:func:`make_critics`).
        extra_loss: builds a population-level loss term from the sampling actor, added to every minibatch's
            loss, e.g. ``lambda actor: DvDLoss(actor, coef=0.01)``; it is then ``population.ppo.extra_loss``.

    Examples:
        >>> from torchrl_htse.experiment import PopulationConfig, make_population
        >>> population = make_population(PopulationConfig(num_agents=2, envs_per_agent=2, steps_per_iteration=8))
        >>> population.ppo.num_agents, population.collector.eval_env.batch_size
        (2, torch.Size([2, 1]))
        >>> population.collector.shutdown()
    """
    check_default_device()
    nets = make_policy_nets(cfg) if nets is None else nets
    n = len(nets)
    if n != cfg.num_agents:
        raise ValueError(f"nets must hold num_agents = {cfg.num_agents} networks, got {n}")
    task = cfg.task
    workers = cfg.collector_workers
    remote = workers > 1 or cfg.ray is not None
    if not remote:
        env = collecting_env(task, (n, cfg.envs_per_agent), cfg.seed)
    else:  # worker w steps its own [n, E / K] environments, seeded seed + 1000 w (+ 1 is the evaluation's)
        env = [
            partial(collecting_env, task, (n, cfg.envs_per_agent // workers), cfg.seed + 1000 * w)
            for w in range(workers)
        ]
    specs = env[0]() if remote else env
    action_spec, obs_dim = specs.action_spec_unbatched, specs.observation_spec["observation"].shape[-1]
    if remote:
        specs.close()
    actor = make_population_actor(nets, action_spec)
    if critic is None:
        critic = make_critics(n, obs_dim)
    ppo = PopulationPPO(
        actor,
        critic,
        **ppo_settings(cfg),
        extra_loss=None if extra_loss is None else extra_loss(actor),
    )
    collector = PopulationCollector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_iteration,
        eval_env=partial(task.build, (n, 1), cfg.seed + 1, in_worker=task.one_simulation_per_process),
        eval_steps=task.max_steps,
        num_workers=workers,
        backend="multiprocessing" if cfg.ray is None else "ray",
        ray_address=None if cfg.ray in (None, "local") else cfg.ray,
    )
    return Population(actor=actor, critic=critic, collector=collector, ppo=ppo)
