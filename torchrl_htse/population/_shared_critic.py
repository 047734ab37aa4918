"""Value networks shared by groups of agents (QD-PPO's quality critic and diversity critic)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_htse.modules import PopulationModule

__all__ = ["SharedCritic"]


class SharedCritic(TensorDictModuleBase):
    """G value networks, each shared by a group of agents: agent ``i`` is valued by critic ``groups[i]``.

    The population is still a batch dimension: an input ``[N, ...]`` is processed in one vmapped
    call, agent ``i``'s rows by its group's network (the G stacked parameter sets are gathered per
    agent, so a group's gradient is the sum of its agents' gradients). Passed as ``critic`` to
    :class:`~torchrl_htse.population.PopulationPPO`, the critics are trained on the pooled data of
    their groups (the sum of the agents' value losses) with an optimiser of their own, one Adam
    state and gradient clipping per group, while actors stay per agent. With one group this is a
    single critic shared by the whole population.

    QD-PPO uses two groups: half the agents on a quality critic (trained on the task reward), half
    on a diversity critic (trained on the novelty reward). The grouping can change between updates
    (:meth:`set_groups`), e.g. when selection brings back agents into other slots.

    Why one :class:`~torchrl_htse.population.PopulationPPO` with grouped critics rather than one
    PopulationPPO per half: the whole population stays one stacked actor, collected by one
    :class:`~torchrl_htse.collectors.PopulationCollector` and updated in one vectorised call, and an
    agent can change halves from one iteration to the next by :meth:`set_groups` alone.

    Args:
        critics: G value networks of one architecture (TensorDict modules writing ``state_value``),
            one per group.
        groups: the group of each agent, ``N`` integers in ``[0, G)``.

    Raises:
        ValueError: if ``groups`` is empty, not 1-D, or holds an index outside ``[0, G)``, or the
            critics differ in architecture.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import ValueOperator
        >>> from torchrl_htse.population import SharedCritic
        >>> critic = SharedCritic([ValueOperator(nn.Linear(6, 1), ["observation"]) for _ in range(2)],
        ...                       groups=[0, 0, 1, 1])  # agents 0, 1: critic 0; agents 2, 3: critic 1
        >>> critic.num_agents, critic.num_groups
        (4, 2)
        >>> td = critic(TensorDict(observation=torch.randn(4, 5, 6), batch_size=[4, 5]))
        >>> td["state_value"].shape
        torch.Size([4, 5, 1])
        >>> bool(torch.allclose(td["state_value"][0], critic.group_module(0)(td[0].clone())["state_value"]))
        True
    """

    def __init__(self, critics: Sequence[TensorDictModuleBase], groups: Sequence[int] | torch.Tensor) -> None:
        super().__init__()
        self.critics = PopulationModule(critics)
        self.in_keys = list(self.critics.in_keys)
        self.out_keys = list(self.critics.out_keys)
        self.register_buffer("groups", self._check_groups(groups, None))

    def _check_groups(self, groups: Sequence[int] | torch.Tensor, num_agents: int | None) -> torch.Tensor:
        value = torch.as_tensor(groups)
        if value.ndim != 1 or value.numel() < 1 or value.is_floating_point() or value.dtype == torch.bool:
            raise ValueError(
                f"groups: expected a 1-D sequence of group indices (one per agent), got {groups!r}"
            )
        value = value.to(torch.long)
        g = self.critics.num_agents
        if (value < 0).any() or (value >= g).any():
            raise ValueError(f"groups: every index must be in [0, {g}) for {g} critics, got {value.tolist()}")
        if num_agents is not None and value.numel() != num_agents:
            raise ValueError(f"groups: expected {num_agents} entries (one per agent), got {value.numel()}")
        return value

    @property
    def num_agents(self) -> int:
        """The population size N."""
        return self.groups.numel()

    @property
    def num_groups(self) -> int:
        """The number of critics G."""
        return self.critics.num_agents

    @torch.no_grad()
    def set_groups(self, groups: Sequence[int] | torch.Tensor) -> None:
        """Reassigns the agents to the critics (in place; N stays the same).

        Raises:
            ValueError: if ``groups`` does not hold N indices in ``[0, G)``.
        """
        self.groups.copy_(self._check_groups(groups, self.num_agents))

    def agents_of(self, group: int) -> list[int]:
        """The agents valued by critic ``group``."""
        self.critics._check_index(group)
        return (self.groups == group).nonzero().flatten().tolist()

    def group_module(self, group: int) -> TensorDictModuleBase:
        """A standalone copy of critic ``group`` (for inspection or export)."""
        return self.critics.agent_module(group)

    def reset_group(self, group: int) -> None:
        """Re-initialises critic ``group``'s parameters (its optimiser state is PopulationPPO's to reset)."""
        self.critics.reset_agent(group)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Values every agent's slice of ``tensordict`` ``[N, ...]`` with its group's critic (in place)."""
        n = self.num_agents
        if tensordict.batch_dims < 1 or tensordict.batch_size[0] != n:
            raise ValueError(
                f"tensordict: expected a leading agent dimension of size num_agents={n}, "
                f"got batch_size={list(tensordict.batch_size)}"
            )
        inputs = tensordict.select(*self.in_keys, strict=True)
        if inputs._has_names():
            inputs.names = None
        params = self.critics.params[self.groups]  # [N]: a differentiable gather of the [G] parameters
        outputs = torch.vmap(self.critics._call_agent, (0, 0))(params, inputs)
        for key in self.out_keys:
            tensordict.set(key, outputs.get(key))
        return tensordict
