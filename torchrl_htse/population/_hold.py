"""A hold on each agent's own trajectory: behaviour cloning toward actions it took before, fading with time.

PPO between two selections can move an agent off a route it had found within a few updates (on MAZE, a
detour through the walls costs return, so the gradient pulls an agent at the goal back behind the last
wall). :class:`TrajectoryHold` anchors an agent to one of its own deterministic evaluation episodes and adds,
at every PPO gradient step, the behaviour-cloning loss of Eq. (3) between the agent's deterministic action
now and the action it took then, on that episode's states. The weight fades linearly from ``coef`` to 0
over ``duration`` iterations after the anchor was set, so the agent is held while its route is new and
free afterwards; anchoring it again (e.g. at the next evaluation where it still succeeds) renews it, and so
does :meth:`renew`, which restarts the weight and keeps the episode. Each anchor may carry a ``label`` (an
int, such as the route class of its episode) that the caller reads back with :meth:`label_of`.

It is a :class:`PopulationPPO` ``regularizer``: a term of the parameters alone, evaluated at every gradient
step and added to the population loss, so agents stay independent (agent ``i``'s term depends only on its
own parameters and anchor) and PPO's fused fast path stays on.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse._keys import ACTION, MASK
from torchrl_htse._validation import check_non_negative, check_positive_int
from torchrl_htse.modules import find_population_module
from torchrl_htse.modules._tanh_normal import TanhNormalMath
from torchrl_htse.objectives import behavior_cloning_loss

from ._fused import _tanh_normal_sampler

__all__ = ["TrajectoryHold"]


class TrajectoryHold:
    """Holds agents near their own anchored trajectories: Eq. (3) toward their own earlier actions.

    The loss, with ``w_i = coef * max(0, 1 - (t - t_i) / duration)`` for an agent anchored at iteration ``t_i``
    (0 for one without an anchor) and ``B_i`` ``steps`` states drawn uniformly from the valid steps of its
    anchored episode at each call (an unbiased estimate of the mean over the episode, at a fixed cost)::

        loss_hold = sum_i w_i * 1/|B_i| sum_{s in B_i} 1/2 ||pi_i(s) - a_i(s)||^2

    where ``pi_i(s)`` is agent ``i``'s deterministic action now and ``a_i(s)`` the one it took in the episode.

    Args:
        actor: the population's sampling actor (the one :class:`PopulationPPO` trains): run under
            ``ExplorationType.DETERMINISTIC`` on the anchored states, batch ``[N, T]``.

    Keyword Args:
        coef: the weight right after anchoring, >= 0 (0: the hold does nothing).
        duration: iterations over which the weight fades to 0, a positive int; ``None`` never fades.
        steps: anchored states per agent in each call, a positive int.
        generator: random generator of those draws (its state is part of :meth:`state_dict`).
        action_key: the action entry of the anchored rollouts and of the actor's output.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl_htse.envs import PointEnv
        >>> from torchrl_htse.modules import make_population_actor
        >>> from torchrl_htse.population import TrajectoryHold
        >>> _ = torch.manual_seed(0)
        >>> net = lambda: TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()),
        ...                                ["observation"], ["loc", "scale"])
        >>> actor = make_population_actor([net(), net()], PointEnv(1).action_spec_unbatched)
        >>> hold = TrajectoryHold(actor, coef=1.0, duration=10)
        >>> episode = PointEnv((2, 1), seed=0).rollout(20, actor)[:, 0]  # [N, T], one episode per agent
        >>> hold.anchor(0, episode[0], iteration=5)
        >>> hold.set_iteration(5)
        >>> hold()["loss_hold"].item() > 0  # the sampled actions differ from the mean ones
        True
        >>> hold.set_iteration(15)  # faded out
        >>> hold()["loss_hold"].item()
        0.0
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        *,
        coef: float,
        duration: int | None,
        steps: int = 64,
        generator: torch.Generator | None = None,
        action_key: Any = ACTION,
    ) -> None:
        check_non_negative("coef", coef)
        if duration is not None:
            check_positive_int("duration", duration)
        self.actor = actor
        population = find_population_module(actor, name="actor")
        self.num_agents = population.num_agents
        self._fast = _plain_tensor_actor(actor, population)
        self.in_keys = list(dict.fromkeys(actor.in_keys))
        self.action_key = action_key
        self.steps = check_positive_int("steps", steps)
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.coef = float(coef)
        self.duration = duration
        self.iteration = 0
        self.since = torch.full((self.num_agents,), -1, dtype=torch.long)  #: anchoring iteration, -1: none
        self.inputs: TensorDictBase | None = None  #: ``[N, T]`` anchored actor inputs
        self.actions: torch.Tensor | None = None  #: ``[N, T, A]`` anchored actions
        self.mask: torch.Tensor | None = None  #: ``[N, T]`` valid steps
        self.labels = torch.full((self.num_agents,), -1, dtype=torch.long)  #: each anchor's label, -1: none

    # ------------------------------------------------------------------ anchors
    def anchor(
        self, agent: int, episode: TensorDictBase, *, iteration: int, label: int | None = None
    ) -> None:
        """Anchor ``agent`` to ``episode`` ``[T]`` (its own deterministic rollout: the actor's inputs, the
        actions and, if present, the ``("collector", "mask")`` of valid steps), from ``iteration`` on;
        ``label``, a non-negative int (or ``None``), says what the episode is (:meth:`label_of`)."""
        agent = self._check_agent(agent)
        if label is not None and (isinstance(label, bool) or not isinstance(label, int) or label < 0):
            raise ValueError(f"label must be None or a non-negative int, got {label!r}")
        if episode.batch_dims != 1:
            raise ValueError(
                f"episode: expected one trajectory with batch size [T], got {list(episode.batch_size)}"
            )
        missing = [k for k in (*self.in_keys, self.action_key) if k not in episode.keys(include_nested=True)]
        if missing:
            raise ValueError(f"episode: lacks the entries {missing} (the actor's inputs and the action)")
        episode = episode.detach()  # a target, never differentiated through
        t = episode.batch_size[0]
        mask = (
            episode.get(MASK)
            if MASK in episode.keys(include_nested=True)
            else torch.ones(t, dtype=torch.bool)
        )
        if not mask.any():
            raise ValueError("episode: has no valid step in ('collector', 'mask')")
        self._ensure_storage(episode)
        length = self.mask.shape[1]
        if t > length:  # a longer episode than any before: widen the storage
            self._widen(t)
            length = t
        self.inputs[agent] = _pad(episode.select(*self.in_keys), length)
        self.actions[agent] = _pad_tensor(episode.get(self.action_key), length)
        self.mask[agent] = _pad_tensor(mask.bool(), length, fill=False)
        self.since[agent] = int(iteration)
        self.labels[agent] = -1 if label is None else label

    def renew(self, agent: int, *, iteration: int) -> None:
        """Hold ``agent`` at full weight again from ``iteration`` on, on the episode it is anchored to.

        Raises:
            ValueError: if ``agent`` has no anchor.
        """
        if not self.is_held(agent):
            raise ValueError(f"renew: agent {agent} has no anchor (anchor it first)")
        self.since[agent] = int(iteration)

    def is_held(self, agent: int) -> bool:
        """Whether ``agent`` has an anchor (its weight may have faded to 0)."""
        return bool(self.since[self._check_agent(agent)] >= 0)

    def label_of(self, agent: int) -> int | None:
        """The label ``agent``'s anchor was set with (``None``: no anchor, or none given)."""
        label = int(self.labels[self._check_agent(agent)])
        return label if self.is_held(agent) and label >= 0 else None

    def anchor_of(self, agent: int) -> dict[str, Any] | None:
        """``agent``'s anchor (its episode and since when), to restore it later with :meth:`set_anchor`."""
        agent = self._check_agent(agent)
        if self.since[agent] < 0:
            return None
        valid = int(self.mask[agent].nonzero().max()) + 1
        episode = self.inputs[agent, :valid].clone()
        episode.set(self.action_key, self.actions[agent, :valid].clone())
        episode.set(MASK, self.mask[agent, :valid].clone())
        return {"episode": episode, "iteration": int(self.since[agent]), "label": self.label_of(agent)}

    def set_anchor(self, agent: int, anchor: dict[str, Any] | None, *, iteration: int | None = None) -> None:
        """Give ``agent`` an anchor :meth:`anchor_of` returned (from ``iteration`` on if given, else since it
        was set); ``None`` releases it."""
        if anchor is None:
            self.release(agent)
            return
        since = anchor["iteration"] if iteration is None else iteration
        self.anchor(agent, anchor["episode"], iteration=since, label=anchor.get("label"))

    def release(self, agent: int) -> None:
        """``agent`` is held no more (e.g. it was mutated)."""
        self.since[self._check_agent(agent)] = -1

    def set_iteration(self, iteration: int) -> None:
        """The training iteration the next updates belong to (the weights fade with it)."""
        self.iteration = int(iteration)

    def weights(self) -> torch.Tensor:
        """Each agent's weight ``w_i`` ``[N]`` at the current iteration."""
        held = self.since >= 0
        if self.duration is None:
            fade = torch.ones(self.num_agents)
        else:
            elapsed = (self.iteration - self.since).clamp_min(0).float()
            fade = (1 - elapsed / self.duration).clamp_min(0)
        return self.coef * fade * held

    # ------------------------------------------------------------------ the loss
    def __call__(self) -> TensorDict:
        """``loss_hold`` (the summed weighted Eq. (3) terms, a scalar) and ``hold_agents`` (how many weigh)."""
        weights = self.weights()
        active = weights > 0
        if self.inputs is None or not active.any():
            zero = torch.zeros(())
            return TensorDict({"loss_hold": zero, "hold_agents": zero.clone()}, [])
        index = self._draw()  # [N, B] steps of each agent's episode
        predicted = self.deterministic_action(_take(self.inputs, index, self._fast is not None))
        target = self.actions.gather(1, index[..., None].expand(*index.shape, self.actions.shape[-1]))
        per_pair = (weights / self.steps)[:, None].expand_as(index)  # w_i / |B_i|
        loss = behavior_cloning_loss(predicted, target, weight=per_pair)
        return TensorDict({"loss_hold": loss, "hold_agents": active.sum().float()}, [])

    def deterministic_action(self, inputs: TensorDictBase | dict[Any, torch.Tensor]) -> torch.Tensor:
        """The agents' deterministic actions ``[N, B, A]`` on ``inputs`` ``[N, B]``: through the actor under
        ``ExplorationType.DETERMINISTIC``, or, for a stacked MLP population with a TanhNormal head, the same
        numbers on plain tensors (``inputs`` then a dict of the population's input tensors)."""
        if self._fast is None:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                return self.actor(inputs).get(self.action_key)
        population, loc_key, math = self._fast
        outputs = population.stacked_plan(population.params, *(inputs[k] for k in population.in_keys))
        loc = dict(zip(population.out_keys, outputs, strict=True))[loc_key]
        return math.squash(math.location(loc))  # TanhNormal.deterministic_sample

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The anchors and the iteration, for checkpoints (the actor's weights are the population's)."""
        return {
            "generator": self.generator.get_state(),
            "since": self.since.clone(),
            "iteration": self.iteration,
            "inputs": None if self.inputs is None else self.inputs.clone(),
            "actions": None if self.actions is None else self.actions.clone(),
            "mask": None if self.mask is None else self.mask.clone(),
            "labels": self.labels.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.generator.set_state(state["generator"])
        self.since = state["since"].clone()
        self.iteration = int(state["iteration"])
        self.inputs, self.actions, self.mask = state["inputs"], state["actions"], state["mask"]
        # checkpoints written before anchors had labels hold none
        self.labels = state.get("labels", torch.full((self.num_agents,), -1, dtype=torch.long)).clone()

    # ------------------------------------------------------------------ helpers
    def _check_agent(self, agent: int) -> int:
        if isinstance(agent, bool) or not isinstance(agent, int) or not 0 <= agent < self.num_agents:
            raise ValueError(f"agent must be an int in [0, {self.num_agents - 1}], got {agent!r}")
        return agent

    def _draw(self) -> torch.Tensor:
        """``steps`` indices per agent, uniform over its valid steps (a prefix: its episode)."""
        lengths = self.mask.sum(-1).clamp_min(1)
        u = torch.rand(self.num_agents, self.steps, generator=self.generator)
        return (u * lengths[:, None]).long().clamp_max(lengths[:, None] - 1)

    def _ensure_storage(self, episode: TensorDictBase) -> None:
        if self.inputs is not None:
            return
        n, t = self.num_agents, episode.batch_size[0]
        self.inputs = episode.select(*self.in_keys).expand(n, t).clone().zero_()
        action = episode.get(self.action_key)
        self.actions = action.new_zeros(n, *action.shape)
        self.mask = torch.zeros(n, t, dtype=torch.bool)

    def _widen(self, length: int) -> None:
        self.inputs = torch.stack([_pad(self.inputs[i], length) for i in range(self.num_agents)])
        self.actions = torch.stack([_pad_tensor(a, length) for a in self.actions])
        self.mask = torch.stack([_pad_tensor(m, length, fill=False) for m in self.mask])


def _pad_tensor(x: torch.Tensor, length: int, *, fill: Any = None) -> torch.Tensor:
    """``x`` ``[T, ...]`` to ``[length, ...]``: repeats of its last step (or ``fill``) after it."""
    t = x.shape[0]
    if t == length:
        return x
    tail = (
        x[-1:].expand(length - t, *x.shape[1:])
        if fill is None
        else x.new_full((length - t, *x.shape[1:]), fill)
    )
    return torch.cat([x, tail])


def _plain_tensor_actor(actor: TensorDictModuleBase, population: Any) -> tuple | None:
    """``(population, loc key, TanhNormalMath)`` where the deterministic action can be computed on plain tensors
    (a stacked MLP population, then TorchRL's TanhNormal), else None."""
    sampler = _tanh_normal_sampler(actor, population)
    if sampler is None or population.stacked_plan is None:
        return None
    read = dict(zip(sampler.dist_keys, sampler.in_keys, strict=True))
    return population, read["loc"], TanhNormalMath.from_kwargs(sampler.distribution_kwargs)


def _take(td: TensorDictBase, index: torch.Tensor, plain: bool) -> TensorDictBase | dict[Any, torch.Tensor]:
    """``td[i, index[i]]`` for every agent ``i``, ``[N, B]`` from ``[N, T]``: a tensordict, or with ``plain``
    a dict of its tensors."""
    rows = torch.arange(index.shape[0])[:, None]
    if plain:
        return {k: td.get(k)[rows, index] for k in td.keys(include_nested=True, leaves_only=True)}
    return td[rows, index]


def _pad(td: TensorDictBase, length: int) -> TensorDictBase:
    """A tensordict ``[T]`` to ``[length]``, each entry padded by :func:`_pad_tensor`."""
    return td.apply(lambda x: _pad_tensor(x, length), batch_size=[length])
