"""Population PPO: one vectorised clipped-PPO update for N independent agents.

One :class:`~torchrl.objectives.ClipPPOLoss` and one :class:`~torchrl.objectives.value.GAE` act on
the whole population: actor and critic are :class:`~torchrl_htse.modules.PopulationModule`
networks (stacked parameters, vmapped), the batch keeps its leading agent dimension
``[N, minibatch]``, and the loss is reduced per agent. Agents stay independent: agent ``i``'s loss
depends only on agent ``i``'s data and parameters, advantages are normalised per agent, gradients
are clipped per agent and the optimiser (:class:`PopulationAdam`) keeps per-agent state. For the usual
set-up (MLP actors and critics, TanhNormal policy, no entropy bonus or extra loss) the minibatch losses
are computed on plain tensors instead (:class:`~torchrl_htse.population._fused.FusedClipPPO`): the
same numbers as ClipPPOLoss's, several times faster.

Two optional pieces let the baselines reuse this update: an ``extra_loss`` evaluated on every
minibatch and added to the population loss (DvD-PPO's log-determinant term, which couples the
agents), and a :class:`SharedCritic` instead of per-agent critics (QD-PPO's group critics).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_htse._keys import ACTION, ACTION_LOG_PROB, DONE, MASK, NEXT, REWARD, TERMINATED
from torchrl_htse._validation import NonFiniteError, check_positive_int
from torchrl_htse.modules import find_population_module

from ._fused import FusedClipPPO
from ._optim import PopulationAdam, clip_grad_norm_per_agent
from ._shared_critic import SharedCritic
from ._stats import episode_returns

__all__ = ["PPO_DEFAULTS", "NonFiniteError", "PPODefaults", "PopulationPPO"]


class PPODefaults(NamedTuple):
    """PPO's settings here: the paper's (lr, minibatch, gamma) and the ones every recipe was measured with."""

    lr: float = 3e-4
    minibatch_size: int = 128
    num_epochs: int = 4
    gamma: float = 0.99
    lmbda: float = 0.95


#: The one place PPO's defaults are set: :class:`PopulationPPO`'s arguments and the recipes' config
#: (:class:`~torchrl_htse.experiment.PopulationConfig`) both default to these.
PPO_DEFAULTS = PPODefaults()

#: Names of the statistics :meth:`PopulationPPO.update` reports itself (an extra loss may not reuse them).
_STAT_KEYS = frozenset(
    {"loss_objective", "loss_critic", "loss_entropy", "grad_norm", "kl", "clip_fraction", "entropy"}
    | {"explained_variance", "return", "reward"}
)

#: A population-level loss term: minibatch ``[N, B]`` -> a scalar, or a tensordict of scalar ``loss_*`` entries.
ExtraLoss = Callable[[TensorDictBase], "torch.Tensor | TensorDictBase"]

#: A term of the parameters alone: ``() ->`` a scalar, or a tensordict of scalar ``loss_*`` entries.
Regularizer = Callable[[], "torch.Tensor | TensorDictBase"]

#: A minibatch's per-agent losses ``[N]`` and extra-loss terms, from its sample indices.
_MinibatchLosses = Callable[[torch.Tensor], tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]


class PopulationPPO(nn.Module):
    """Trains N PPO agents at once with one vectorised update (Schulman et al., 2017, Eq. 7).

    Each call to :meth:`update` takes a batch ``[N, ..., T]`` (time last, as a
    :class:`~torchrl_htse.collectors.PopulationCollector` yields it), computes GAE advantages for
    every agent, then runs ``num_epochs`` passes of minibatch clipped-PPO steps. A minibatch holds
    ``minibatch_size`` samples *per agent* (``[N, minibatch_size]``), drawn from that agent's own
    data; each agent's loss is the mean over its samples, and the population loss is their sum, so
    agent ``i``'s gradient is exactly what a separate PPO learner would get. Advantages are
    normalised per agent and per minibatch, gradients are clipped to ``max_grad_norm`` per agent,
    and :class:`PopulationAdam` keeps per-agent moments and step counts.

    Defaults follow the paper's PPO settings (lr 3e-4, minibatch 128, gamma 0.99); the rest are
    common PPO choices (GAE lambda 0.95, clip 0.2, 4 epochs, value coefficient 0.5, gradient
    norm 0.5, no entropy bonus).

    Args:
        actor: a sampling actor around a :class:`~torchrl_htse.modules.PopulationModule`
            (e.g. :func:`~torchrl_htse.modules.make_population_actor`), writing
            ``action_log_prob`` when collecting.
        critic: a :class:`~torchrl_htse.modules.PopulationModule` of value networks writing
            ``state_value`` (or a module containing exactly one), one critic per agent; or a
            :class:`SharedCritic`, whose G critics are each shared by a group of agents. Shared
            critics are trained on the sum of their agents' value losses by a second optimiser,
            :attr:`critic_optimizer` (a :class:`PopulationAdam` over the G groups), and clipped per
            group; the actors are then clipped on their own, per agent.

    Keyword Args:
        lr: Adam learning rate.
        minibatch_size: samples per agent in one gradient step.
        num_epochs: passes over the batch per update.
        gamma: discount factor.
        lmbda: GAE lambda.
        clip_epsilon: PPO clipping range.
        entropy_coeff: weight of the entropy bonus (0 disables it).
        critic_coeff: weight of the value loss.
        loss_critic_type: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        max_grad_norm: per-agent gradient norm limit; ``None`` disables clipping.
        normalize_advantage: normalise advantages (per agent, per minibatch).
        generator: random generator for the minibatch permutations (default: torch's global one).
        loss_kwargs: further keyword arguments for :class:`~torchrl.objectives.ClipPPOLoss`.
        extra_loss: a population-level term evaluated on every minibatch ``[N, minibatch_size]``
            (the entries the actor and critic read, plus the ``in_keys`` of ``extra_loss`` if it has
            any) and added to the summed population loss before the backward pass: a callable
            returning a scalar tensor, or a tensordict (e.g. a TorchRL ``LossModule``'s output)
            whose scalar ``loss_*`` entries are summed, such as
            :class:`~torchrl_htse.baselines.dvd.DvDLoss`. Its gradient goes through the same
            per-agent clipping and optimiser. The mean over the gradient steps of each scalar entry
            (the ``loss_*`` ones and diagnostics such as DvD's ``log_det``) is reported in the
            statistics under its name (``loss_extra`` for a plain tensor), the same value for every
            agent.
        regularizer: a term of the parameters alone, ``() -> scalar tensor or tensordict`` like
            ``extra_loss``'s output, evaluated at every gradient step and added to the loss (e.g.
            :class:`~torchrl_htse.population.TrajectoryHold`). Unlike ``extra_loss`` it reads no
            minibatch, so the fused losses stay on; its entries are reported the same way. Also settable
            afterwards as :attr:`regularizer`.

    Raises:
        ValueError: if actor and critic hold different population sizes, a trainable parameter is
            not stacked per agent, or a hyperparameter is out of range.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl.modules import ValueOperator
        >>> from torchrl_htse.collectors import PopulationCollector
        >>> from torchrl_htse.modules import PopulationModule, make_population_actor
        >>> from torchrl_htse.envs import PointEnv
        >>> from torchrl_htse.population import PopulationPPO
        >>> _ = torch.manual_seed(0)
        >>> N, E = 4, 8
        >>> env = PointEnv((N, E), seed=0)
        >>> actor = make_population_actor(
        ...     [TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()),
        ...                       ["observation"], ["loc", "scale"]) for _ in range(N)],
        ...     env.action_spec_unbatched,
        ... )
        >>> critic = PopulationModule([ValueOperator(nn.Linear(6, 1), ["observation"]) for _ in range(N)])
        >>> ppo = PopulationPPO(actor, critic, minibatch_size=64, num_epochs=2)
        >>> collector = PopulationCollector(env, actor, frames_per_batch=N * E * 32, total_frames=N * E * 64,
        ...                                 eval_env=PointEnv((N, 1)))
        >>> for data in collector:
        ...     stats = ppo.update(data)  # one vectorised update for all agents
        ...     collector.update_policy_weights_()
        >>> stats.batch_size, sorted(stats.keys())[:4]
        (torch.Size([4]), ['clip_fraction', 'entropy', 'explained_variance', 'grad_norm'])
        >>> ppo.reset_agent(2)  # agent 2 mutated: fresh critic and optimiser state
        >>> collector.shutdown()
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        critic: TensorDictModuleBase,
        *,
        lr: float = PPO_DEFAULTS.lr,
        minibatch_size: int = PPO_DEFAULTS.minibatch_size,
        num_epochs: int = PPO_DEFAULTS.num_epochs,
        gamma: float = PPO_DEFAULTS.gamma,
        lmbda: float = PPO_DEFAULTS.lmbda,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 0.5,
        loss_critic_type: str = "l2",
        max_grad_norm: float | None = 0.5,
        normalize_advantage: bool = True,
        generator: torch.Generator | None = None,
        loss_kwargs: dict[str, Any] | None = None,
        extra_loss: ExtraLoss | None = None,
        regularizer: Regularizer | None = None,
    ) -> None:
        super().__init__()
        self.actor_population = find_population_module(actor, name="actor")
        n = self.actor_population.num_agents
        #: The critic's :class:`SharedCritic` when agents share critics, else None.
        self.shared_critic: SharedCritic | None = critic if isinstance(critic, SharedCritic) else None
        if self.shared_critic is not None:
            self.critic_population = None
            critic_agents = self.shared_critic.num_agents
        else:
            self.critic_population = find_population_module(critic, name="critic")
            critic_agents = self.critic_population.num_agents
        if critic_agents != n:
            raise ValueError(f"critic: holds {critic_agents} agents, the actor holds {n}; they must match.")
        for name, term in (("extra_loss", extra_loss), ("regularizer", regularizer)):
            if term is not None and not callable(term):
                raise ValueError(f"{name}: expected a callable or None, got {type(term).__name__}.")
        check_positive_int("minibatch_size", minibatch_size)
        check_positive_int("num_epochs", num_epochs)
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma: expected a float in [0, 1], got {gamma!r}.")
        if not 0 <= lmbda <= 1:
            raise ValueError(f"lmbda: expected a float in [0, 1], got {lmbda!r}.")
        if not clip_epsilon > 0:
            raise ValueError(f"clip_epsilon: expected a positive float, got {clip_epsilon!r}.")
        if entropy_coeff < 0 or critic_coeff < 0:
            raise ValueError(
                f"entropy_coeff, critic_coeff: expected non-negative floats, got {entropy_coeff!r}, "
                f"{critic_coeff!r}."
            )
        if max_grad_norm is not None and not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm: expected a positive float or None, got {max_grad_norm!r}.")
        self.num_agents = n
        self.minibatch_size = minibatch_size
        self.num_epochs = num_epochs
        self.clip_epsilon = float(clip_epsilon)
        self.max_grad_norm = max_grad_norm
        self.generator = generator
        self.actor = actor
        self.critic = critic
        self.loss_module = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coeff > 0,
            entropy_coeff=entropy_coeff if entropy_coeff > 0 else None,
            critic_coeff=critic_coeff,
            loss_critic_type=loss_critic_type,
            normalize_advantage=normalize_advantage,
            normalize_advantage_exclude_dims=(0,),  # statistics per agent
            reduction="none",  # reduced per agent below
            **(loss_kwargs or {}),
        )
        self.advantage_module = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
        self.extra_loss = extra_loss
        #: ``() -> loss`` added at every gradient step (see the ``regularizer`` argument); None: none.
        self.regularizer = regularizer
        params = list(self.loss_module.parameters())
        #: Optimiser of the shared critics (one Adam state per group); None with per-agent critics.
        self.critic_optimizer: PopulationAdam | None = None
        self._critic_params: list[torch.Tensor] = []
        if self.shared_critic is not None:
            shared = {id(p) for p in self.shared_critic.parameters()}
            self._critic_params = [p for p in params if id(p) in shared]
            params = [p for p in params if id(p) not in shared]
            self.critic_optimizer = PopulationAdam(self._critic_params, self.shared_critic.num_groups, lr=lr)
        self.optimizer = PopulationAdam(params, n, lr=lr)
        self._params = params
        self.num_updates = 0
        #: ClipPPOLoss's losses computed on plain tensors where the set-up allows (see :mod:`._fused`);
        #: None: every minibatch goes through :attr:`loss_module`.
        self._fused = (
            None
            if extra_loss is not None
            else FusedClipPPO.build(self.loss_module, actor, self.actor_population, critic)
        )

    # ------------------------------------------------------------------ update
    def _check_batch(self, data: TensorDictBase) -> None:
        if not isinstance(data, TensorDictBase):
            raise ValueError(f"data: expected a TensorDict, got {type(data).__name__}.")
        if data.batch_dims < 2 or data.batch_size[0] != self.num_agents:
            raise ValueError(
                f"data: expected a batch of shape [N, ..., T] with N = {self.num_agents} agents first and "
                f"time last, got batch_size={list(data.batch_size)}."
            )
        keys = self.loss_module.tensor_keys
        needed = [
            *self.actor_population.in_keys,
            keys.action,
            keys.sample_log_prob,
            (NEXT, REWARD),
            (NEXT, DONE),
            (NEXT, TERMINATED),
        ]
        present = set(data.keys(include_nested=True))
        if MASK in present and not data.get(MASK).all():
            raise ValueError(
                "data: holds zero-padded trajectories (a ('collector', 'mask') entry with padding); "
                "collect with split_trajs=False for PPO."
            )
        missing = [k for k in needed if k not in present]
        if missing:
            raise ValueError(
                f"data: missing entries {missing}; a collected batch with sampled actions and their "
                f"log-probabilities ('{ACTION}', '{ACTION_LOG_PROB}') is expected."
            )

    def update(self, data: TensorDictBase) -> TensorDict:
        """Runs one PPO update of all agents on ``data`` and returns per-agent statistics.

        Args:
            data: a collected batch ``[N, ..., T]`` (time last). GAE entries (``advantage``,
                ``value_target``, ``state_value``) are written into it.

        Returns:
            A tensordict of batch size ``[N]`` with, per agent: ``return`` (mean return of the
            episodes ending in the batch, NaN if none; see :func:`episode_returns`), ``reward``
            (mean step reward), ``loss_objective``, ``loss_critic``, ``loss_entropy`` and
            ``grad_norm`` (means over the gradient steps, norm before clipping; of the actor alone
            with a :class:`SharedCritic`), the ``extra_loss`` entries if any, and, measured on
            the whole batch after the update, ``kl`` (KL(old || new), the k3 estimator),
            ``clip_fraction`` (share of samples whose probability ratio left ``1 +- clip_epsilon``),
            ``entropy`` (one-sample Monte-Carlo estimate) and ``explained_variance`` of the value
            network before the update.

        Raises:
            ValueError: if ``data`` is not ``[N, ..., T]`` or lacks the entries PPO needs.
        """
        self._check_batch(data)
        n = self.num_agents
        self._check_finite_inputs(data)
        if data._has_names():
            data.names = None
        with torch.no_grad():
            self.advantage_module(data)
        flat = data.reshape(n, -1)
        sums, extra_sums, steps = self._epochs(flat.batch_size[1], self._minibatch_losses(flat))
        self._check_finite_result(sums)
        self.num_updates += 1
        stats = {k: v / steps for k, v in sums.items()}
        stats.update({k: (v / steps).expand(n).clone() for k, v in extra_sums.items()})
        stats.update(self._policy_stats(flat))
        stats["explained_variance"] = _explained_variance(flat)
        stats["return"] = episode_returns(data)
        stats["reward"] = data.get((NEXT, REWARD)).reshape(n, -1).mean(-1).detach()
        return TensorDict(stats, batch_size=[n])

    def _minibatch_losses(self, flat: TensorDictBase) -> _MinibatchLosses:
        """How a minibatch's losses are computed: fused on one tensor of rows where possible, else by the loss module."""
        fused = None if self._fused is None else self._fused.rows(flat)
        if fused is None:
            return self._loss_module_losses(flat)
        rows, columns = fused

        def losses(idx: torch.Tensor) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
            return self._fused.losses(rows[:, idx], columns), {}

        return losses

    def _loss_module_losses(self, flat: TensorDictBase) -> _MinibatchLosses:
        """Per-agent losses of a minibatch (by sample index) through :attr:`loss_module` and ``extra_loss``."""
        # Minibatches only carry what the loss reads (indexing every entry costs time).
        keys = self.loss_module.tensor_keys
        critic_keys = (
            self.shared_critic if self.shared_critic is not None else self.critic_population
        ).in_keys
        needed = {
            *self.actor_population.in_keys,
            *critic_keys,
            *getattr(self.extra_loss, "in_keys", ()),
            keys.action,
            keys.sample_log_prob,
            keys.advantage,
            keys.value_target,
            keys.value,
        }
        train = flat.select(*needed, strict=False)
        n = self.num_agents

        def losses(idx: torch.Tensor) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
            minibatch = train[:, idx]
            out = self.loss_module(minibatch)
            per_agent = {k: v.reshape(n, -1).mean(-1) for k, v in out.items() if k.startswith("loss_")}
            extra = (
                self._loss_terms(self.extra_loss(minibatch), "extra_loss")
                if self.extra_loss is not None
                else {}
            )
            return per_agent, extra

        return losses

    def _epochs(
        self, num_samples: int, losses: _MinibatchLosses
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], int]:
        """``num_epochs`` passes of minibatch gradient steps; returns the summed statistics and the step count."""
        n = self.num_agents
        mb = min(self.minibatch_size, num_samples)
        sums = {k: torch.zeros(n) for k in ("loss_objective", "loss_critic", "loss_entropy", "grad_norm")}
        extra_sums: dict[str, torch.Tensor] = {}
        steps = 0
        for _ in range(self.num_epochs):
            perm = torch.randperm(num_samples, generator=self.generator)
            for idx in perm.split(mb):
                per_agent, extra = losses(idx)
                if self.regularizer is not None:
                    extra = {**extra, **self._loss_terms(self.regularizer(), "regularizer")}
                loss = sum(per_agent.values()).sum()
                if extra:
                    loss = loss + sum(v for k, v in extra.items() if k.startswith("loss_"))
                    for k, v in extra.items():
                        extra_sums[k] = extra_sums.get(k, 0.0) + v.detach()
                sums["grad_norm"] += self._gradient_step(loss)
                for k, v in per_agent.items():
                    if k in sums:
                        sums[k] += v.detach()
                steps += 1
        return sums, extra_sums, steps

    def _gradient_step(self, loss: torch.Tensor) -> torch.Tensor:
        """Backward pass, per-agent clipping and one optimiser step; returns the per-agent norms before clipping."""
        limit = float("inf") if self.max_grad_norm is None else self.max_grad_norm
        self.optimizer.zero_grad(set_to_none=True)
        if self.critic_optimizer is not None:
            self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norms = clip_grad_norm_per_agent(self._params, limit, self.num_agents)
        self.optimizer.step()
        if self.critic_optimizer is not None:
            clip_grad_norm_per_agent(self._critic_params, limit, self.shared_critic.num_groups)
            self.critic_optimizer.step()
        return norms

    def _check_finite_inputs(self, data: TensorDictBase) -> None:
        n = self.num_agents
        for key in (*self.actor_population.in_keys, (NEXT, REWARD)):
            value = data.get(key, None)
            if value is None or not value.is_floating_point():
                continue
            finite = value.reshape(n, -1).isfinite().all(-1)
            if not finite.all():
                agents = (~finite).nonzero().squeeze(-1).tolist()
                raise NonFiniteError(
                    f"data: {key!r} holds NaN or inf for agents {agents}: the environment or the policy gave "
                    "non-finite numbers; nothing was updated",
                    agents,
                )

    def _check_finite_result(self, sums: dict[str, torch.Tensor]) -> None:
        """After the update: every agent's losses and parameters are finite (one reduction per tensor)."""
        n = self.num_agents
        losses = sum(sums[k] for k in ("loss_objective", "loss_critic", "loss_entropy")).isfinite()
        params = torch.stack([p.detach().reshape(n, -1).isfinite().all(-1) for p in self._params]).all(0)
        if not (losses & params).all():
            agents = (~(losses & params)).nonzero().squeeze(-1).tolist()
            raise NonFiniteError(
                f"the PPO update made the loss or the parameters of agents {agents} NaN or inf (a learning "
                f"rate too large, or exploding gradients?)",
                agents,
            )

    def _loss_terms(self, out: Any, name: str) -> dict[str, torch.Tensor]:
        """The scalar entries of an extra loss's or the regularizer's output ``out``: ``loss_*`` ones are trained
        on, the others only reported."""
        if isinstance(out, TensorDictBase):
            terms = {
                k: v
                for k, v in out.items()
                if isinstance(k, str)
                and (k.startswith("loss_") or (isinstance(v, torch.Tensor) and v.numel() == 1))
            }
        elif isinstance(out, torch.Tensor):
            terms = {"loss_extra" if name == "extra_loss" else f"loss_{name}": out}
        else:
            raise ValueError(
                f"{name}: expected it to return a tensor or a TensorDict, got {type(out).__name__}."
            )
        for k, v in terms.items():
            if v.numel() != 1:
                raise ValueError(f"{name}: entry {k!r} has shape {list(v.shape)}, expected a scalar.")
            if k in _STAT_KEYS:
                raise ValueError(f"{name}: its entry {k!r} has the name of a PPO statistic; rename it.")
        if not any(k.startswith("loss_") for k in terms):
            raise ValueError(f"{name}: returned a TensorDict without 'loss_*' entries.")
        return {k: v.reshape(()) for k, v in terms.items()}

    @torch.no_grad()
    def _policy_stats(self, flat: TensorDictBase) -> dict[str, torch.Tensor]:
        keys = self.loss_module.tensor_keys
        n = self.num_agents
        td = flat.select(*self.actor_population.in_keys, keys.action, keys.sample_log_prob).copy()
        dist = self.actor.get_dist(td)
        log_prob = dist.log_prob(td.get(keys.action))
        log_ratio = (log_prob - td.get(keys.sample_log_prob)).reshape(n, -1)
        ratio = log_ratio.exp()
        kl = ((ratio - 1) - log_ratio).mean(-1)
        clip_fraction = ((ratio - 1).abs() > self.clip_epsilon).float().mean(-1)
        sample = dist.rsample()
        entropy = -dist.log_prob(sample).reshape(n, -1).mean(-1)
        return {"kl": kl, "clip_fraction": clip_fraction, "entropy": entropy}

    def set_lr(self, lr: float) -> None:
        """Sets the learning rate of every agent (and of the shared critics), e.g. for an annealed schedule.

        Raises:
            ValueError: if ``lr`` is not a positive finite float.
        """
        if isinstance(lr, bool) or not isinstance(lr, int | float) or not 0 < lr < float("inf"):
            raise ValueError(f"lr: expected a positive finite float, got {lr!r}.")
        for optimizer in (self.optimizer, self.critic_optimizer):
            if optimizer is not None:
                for group in optimizer.param_groups:
                    group["lr"] = float(lr)

    @property
    def lr(self) -> float:
        """The agents' learning rate now."""
        return float(self.optimizer.param_groups[0]["lr"])

    # ------------------------------------------------------------------ per-agent operations
    def reset_agent(
        self,
        agent: int,
        *,
        actor: nn.Module | TensorDictBase | None = None,
        critic: nn.Module | TensorDictBase | None = None,
        reset_critic: bool = True,
    ) -> None:
        """Prepares agent ``agent`` to learn afresh after a mutation.

        Its optimiser state (moments, step count) is zeroed; the other agents' is kept.

        Args:
            agent: index in ``[0, N)``.

        Keyword Args:
            actor: new actor parameters for the agent (a module or a tensordict, see
                :meth:`PopulationModule.set_agent`); ``None`` keeps the current ones (e.g. when
                they were already replaced through the collector).
            critic: new critic parameters; ``None`` re-initialises the critic if ``reset_critic``.
                Not allowed with a :class:`SharedCritic`.
            reset_critic: re-initialise the critic when ``critic`` is not given. Ignored with a
                :class:`SharedCritic`: a shared critic belongs to its group, not to the agent
                (:meth:`SharedCritic.reset_group` resets one).

        After this, call the collector's ``update_policy_weights_()`` so collection uses the new
        actor (``PopulationCollector.set_agent`` does it for you).

        Raises:
            ValueError: if ``agent`` is out of range or the new parameters do not fit, or ``critic``
                is given with a :class:`SharedCritic`.
        """
        if self.shared_critic is not None:
            if critic is not None:
                raise ValueError(
                    "critic: agents share critics (SharedCritic); an agent has no critic of its own."
                )
            if actor is not None:
                self.actor_population.set_agent(agent, actor)
            self.optimizer.reset_agent(agent)
            return
        if actor is not None:
            self.actor_population.set_agent(agent, actor)
        if critic is not None:
            self.critic_population.set_agent(agent, critic)
        elif reset_critic:
            self.critic_population.reset_agent(agent)
        self.optimizer.reset_agent(agent)


def _explained_variance(flat: TensorDictBase) -> torch.Tensor:
    n = flat.batch_size[0]
    value = flat.get("state_value").reshape(n, -1)
    target = flat.get("value_target").reshape(n, -1)
    return (1 - (target - value).var(-1) / target.var(-1).clamp(min=1e-8)).detach()
