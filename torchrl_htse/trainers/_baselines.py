"""What the baseline recipes (DvD-PPO, QD-PPO) share: fresh policy networks and a PPO population around them.

The baselines train the same population as HTSE (:func:`~torchrl_htse.trainers.make_population`: the same
environments, collector, evaluation and PPO settings), but their agents start from randomly initialised
policies of HTSE's architecture (an MLP on the observation, 64-64 tanh, writing ``loc``/``scale`` of a
TanhNormal), and their PPO update may carry an extra loss (DvD's log-determinant) or shared critics
(QD-PPO's quality and diversity critics).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP

from torchrl_htse._keys import POSITION
from torchrl_htse.population import PopulationPPO

from ._config import PopulationConfig
from ._factories import Population, make_population, make_task_env


def task_dims(task: str) -> tuple[int, int, int]:
    """Sizes of ``task``'s observation, action and position (read from the specs; no simulation starts).

    Examples:
        >>> from torchrl_htse.trainers import task_dims
        >>> task_dims("point")
        (6, 2, 2)
    """
    env = make_task_env(task, 1)
    dims = tuple(env.observation_spec[key].shape[-1] for key in ("observation", POSITION))
    action_dim = env.action_spec_unbatched.shape[-1]
    env.close()
    return dims[0], action_dim, dims[1]


def make_policy_nets(
    cfg: PopulationConfig, *, num_cells: Sequence[int] = (64, 64), activation_class: type[nn.Module] = nn.Tanh
) -> list[TensorDictModule]:
    """``cfg.num_agents`` freshly initialised ``observation -> (loc, scale)`` networks for ``cfg.env``.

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
        >>> from torchrl_htse.trainers import PopulationConfig, make_policy_nets
        >>> nets = make_policy_nets(PopulationConfig(num_agents=3))
        >>> out = nets[0](TensorDict(observation=torch.zeros(5, 6), batch_size=[5]))
        >>> len(nets), out["loc"].shape, bool((out["scale"] > 0).all())
        (3, torch.Size([5, 2]), True)
    """
    if isinstance(num_cells, int) or not all(
        isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in num_cells
    ):
        raise ValueError(f"num_cells must be a sequence of positive ints, got {num_cells!r}")
    observation_dim, action_dim, _ = task_dims(cfg.env)
    return [
        TensorDictModule(
            nn.Sequential(
                MLP(
                    in_features=observation_dim,
                    out_features=2 * action_dim,
                    num_cells=list(num_cells),
                    activation_class=activation_class,
                ),
                NormalParamExtractor(),
            ),
            in_keys=["observation"],
            out_keys=["loc", "scale"],
        )
        for _ in range(cfg.num_agents)
    ]


@dataclass
class BaselinePopulation(Population):
    """A :class:`~torchrl_htse.trainers.Population` whose checkpoint also holds the shared critics' optimiser.

    With a :class:`~torchrl_htse.population.SharedCritic` the critics are trained by
    ``ppo.critic_optimizer``; its state is saved and restored with the rest.
    """

    def state_dict(self) -> dict:
        state = super().state_dict()
        if self.ppo.critic_optimizer is not None:
            state["critic_optimizer"] = self.ppo.critic_optimizer.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if self.ppo.critic_optimizer is not None:
            self.ppo.critic_optimizer.load_state_dict(state["critic_optimizer"])


def make_baseline_population(
    cfg: PopulationConfig,
    *,
    critic: TensorDictModuleBase | None = None,
    extra_loss: Callable[[TensorDictModuleBase], Callable] | None = None,
    nets: Sequence[TensorDictModuleBase] | None = None,
) -> BaselinePopulation:
    """HTSE's population (:func:`~torchrl_htse.trainers.make_population`) of fresh agents, with the baseline's learner.

    Environments, collector, evaluation environment and PPO settings (``lr``, ``minibatch_size``,
    ``ppo_epochs``, ``gamma``, ``gae_lambda``, seed) are those of :func:`~torchrl_htse.trainers.make_population`; only the
    PPO learner is rebuilt, around ``critic`` (default: one critic per agent) and with the term
    ``extra_loss(actor)`` added to every minibatch's loss.

    Args:
        cfg: the population settings.

    Keyword Args:
        critic: the value networks, e.g. a :class:`~torchrl_htse.population.SharedCritic`; ``None``
            keeps one critic per agent.
        extra_loss: builds a population-level loss term from the population's sampling actor, e.g.
            ``lambda actor: DvDLoss(actor, coef=0.01)`` (see :func:`make_dvd_population`); the term is
            then ``population.ppo.extra_loss``.
        nets: the agents' ``loc``/``scale`` networks; default :func:`make_policy_nets`.

    Examples:
        >>> from torchrl_htse.trainers import PopulationConfig, make_baseline_population
        >>> population = make_baseline_population(PopulationConfig(num_agents=2, envs_per_agent=2, steps_per_iteration=8))
        >>> population.ppo.num_agents, population.collector.eval_env.batch_size
        (2, torch.Size([2, 1]))
        >>> population.collector.shutdown()
    """
    population = make_population(cfg, make_policy_nets(cfg) if nets is None else nets)
    critic = population.critic if critic is None else critic
    ppo = PopulationPPO(
        population.actor,
        critic,
        lr=cfg.lr,
        minibatch_size=cfg.minibatch_size,
        num_epochs=cfg.ppo_epochs,
        gamma=cfg.gamma,
        lmbda=cfg.gae_lambda,
        generator=torch.Generator().manual_seed(cfg.seed),
        extra_loss=None if extra_loss is None else extra_loss(population.actor),
    )
    return BaselinePopulation(actor=population.actor, critic=critic, collector=population.collector, ppo=ppo)
