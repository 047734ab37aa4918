"""ClipPPOLoss's per-agent losses on plain tensors: the fast path of :class:`PopulationPPO`.

For the usual population (MLP actor and critics that :class:`~torchrl_htse.modules.PopulationModule`
runs as batched matrix products, a TanhNormal policy, no entropy bonus), one minibatch's clipped
objective and value loss are a few dozen tensor operations; TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` computes the same numbers through tensordicts, a
distribution object and parameter swaps, which cost several times as much at these sizes.
:class:`FusedClipPPO` computes them from one ``[N, S, F]`` tensor holding every sample's inputs
(its rows are gathered once per minibatch), in the same operations as ClipPPOLoss and TanhNormal,
so the results agree to float rounding. :meth:`FusedClipPPO.build` returns ``None`` for any set-up
it does not cover, and :class:`PopulationPPO` then keeps ClipPPOLoss.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential
from torch.nn import functional as F
from torchrl.modules import TanhNormal
from torchrl.objectives import ClipPPOLoss

from torchrl_htse.modules import PopulationModule
from torchrl_htse.modules._tanh_normal import TanhNormalMath

__all__ = ["FusedClipPPO"]

_LOSSES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


class _Columns(NamedTuple):
    """Where each entry sits in the last dimension of the sample rows."""

    actor_inputs: list[slice]
    critic_inputs: list[slice]
    pre_image: slice
    neg_log_det: int
    old_log_prob: int
    advantage: int
    value_target: slice


class FusedClipPPO:
    """The per-agent clipped objective and value loss of a population, from one tensor of sample rows.

    :meth:`rows` lays a flattened batch ``[N, S]`` out as one tensor ``[N, S, F]``;
    :meth:`losses` takes a minibatch of its rows, ``[N, B, F]``, and returns each agent's
    ``loss_objective`` and ``loss_critic`` ``[N]``: the means over its samples of what
    ``ClipPPOLoss(..., reduction="none")`` computes, with advantages standardised per agent.

    Use :meth:`build`; it returns ``None`` where the set-up is not covered.
    """

    def __init__(
        self,
        loss: ClipPPOLoss,
        actor: PopulationModule,
        critic: PopulationModule,
        sampler: ProbabilisticTensorDictModule,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.keys = loss.tensor_keys
        read = dict(zip(sampler.dist_keys, sampler.in_keys, strict=True))
        self.loc_key, self.scale_key = read["loc"], read["scale"]
        self.tanh_normal = TanhNormalMath.from_kwargs(sampler.distribution_kwargs)
        self.clip_bounds = tuple(float(b) for b in loss._clip_bounds)
        self.critic_coeff = float(loss.critic_coeff)
        self.distance = _LOSSES[loss.loss_critic_type]
        self.normalize_advantage = bool(loss.normalize_advantage)
        self.eps = torch.finfo(torch.float).resolution  # torchrl's _standardize

    @classmethod
    def build(
        cls, loss: ClipPPOLoss, actor: object, population: PopulationModule, critic: object
    ) -> FusedClipPPO | None:
        """The fused losses for ``loss`` (built on ``actor`` and ``critic``), or None if not covered.

        Covered: a ``ClipPPOLoss`` without entropy bonus, value clipping, delayed actor, importance-ratio
        cap or advantage normaliser, with a critic; an actor made of its
        :class:`~torchrl_htse.modules.PopulationModule` and a TanhNormal sampling module; actor and
        critic populations that both have a :attr:`~PopulationModule.stacked_plan`.
        """
        if type(loss) is not ClipPPOLoss or not isinstance(critic, PopulationModule):
            return None
        if (
            loss.entropy_bonus
            or loss.clip_value
            or loss.delay_actor
            or loss.max_importance_ratio is not None
            or loss.advantage_norm is not None
            or not loss._has_critic
            or loss.loss_critic_type not in _LOSSES
        ):
            return None
        if population.stacked_plan is None or critic.stacked_plan is None:
            return None
        trained = {id(p) for p in loss.parameters()}  # the fused losses must reach the same tensors
        if not all(id(p) in trained for p in (*population.parameters(), *critic.parameters())):
            return None
        if critic.out_keys != [loss.tensor_keys.value]:
            return None
        sampler = _tanh_normal_sampler(actor, population)
        if sampler is None:
            return None
        return cls(loss, population, critic, sampler)

    # ------------------------------------------------------------------ the sample rows
    def rows(self, flat: TensorDictBase) -> tuple[torch.Tensor, _Columns] | None:
        """All per-sample inputs of the losses, ``[N, S, F]``, and their columns; None if they do not fit.

        They fit when every entry is a floating-point ``[N, S, F]`` tensor (``[N, S]`` for the
        log-probability) of one dtype.
        """
        keys = self.keys
        inputs = list(dict.fromkeys([*self.actor.in_keys, *self.critic.in_keys]))
        parts = [flat.get(key) for key in inputs]
        action = flat.get(keys.action)
        parts += [flat.get(keys.sample_log_prob).unsqueeze(-1), flat.get(keys.advantage)]
        parts += [flat.get(keys.value_target), action]
        dtype = action.dtype
        if not dtype.is_floating_point or any(p.dim() != 3 or p.dtype != dtype for p in parts):
            return None
        pre_image, neg_log_det = self.tanh_normal.pre_image(parts.pop())
        parts += [pre_image, neg_log_det.unsqueeze(-1)]
        ends = torch.tensor([p.shape[-1] for p in parts]).cumsum(0).tolist()
        where = [slice(end - p.shape[-1], end) for p, end in zip(parts, ends, strict=True)]
        by_key = dict(zip(inputs, where, strict=False))
        columns = _Columns(
            actor_inputs=[by_key[k] for k in self.actor.in_keys],
            critic_inputs=[by_key[k] for k in self.critic.in_keys],
            old_log_prob=where[-5].start,
            advantage=where[-4].start,
            value_target=where[-3],
            pre_image=where[-2],
            neg_log_det=where[-1].start,
        )
        return torch.cat(parts, -1), columns

    # ------------------------------------------------------------------ the losses
    def losses(self, rows: torch.Tensor, columns: _Columns) -> dict[str, torch.Tensor]:
        """Per-agent ``loss_objective`` and ``loss_critic`` ``[N]`` on the minibatch ``rows`` ``[N, B, F]``."""
        advantage = self._advantage(rows[..., columns.advantage])
        log_weight = self._log_prob(rows, columns) - rows[..., columns.old_log_prob]
        gain1 = log_weight.exp() * advantage
        gain2 = log_weight.clamp(*self.clip_bounds).exp() * advantage
        objective = -torch.minimum(gain1, gain2)
        (value,) = self.critic.stacked_plan(
            self.critic.params, *(rows[..., c] for c in columns.critic_inputs)
        )
        critic = self.critic_coeff * self.distance(rows[..., columns.value_target], value, reduction="none")
        return {"loss_objective": objective.mean(-1), "loss_critic": critic.mean((-2, -1))}

    def _advantage(self, advantage: torch.Tensor) -> torch.Tensor:
        """Advantages ``[N, B]`` standardised per agent, as ClipPPOLoss does with ``exclude_dims=(0,)``."""
        if not self.normalize_advantage or advantage.numel() <= 1:
            return advantage
        mean = advantage.mean(-1, keepdim=True)
        std = advantage.std(-1, keepdim=True)
        return (advantage - mean) / std.clamp_min(self.eps)

    def _log_prob(self, rows: torch.Tensor, columns: _Columns) -> torch.Tensor:
        """The current policy's log-probability of each stored action, ``[N, B]`` (TanhNormal's)."""
        outputs = self.actor.stacked_plan(self.actor.params, *(rows[..., c] for c in columns.actor_inputs))
        named = dict(zip(self.actor.out_keys, outputs, strict=True))
        location = self.tanh_normal.location(named[self.loc_key])
        pre_image, neg_log_det = rows[..., columns.pre_image], rows[..., columns.neg_log_det]
        return self.tanh_normal.log_prob(location, named[self.scale_key], pre_image, neg_log_det)


def _tanh_normal_sampler(actor: object, population: PopulationModule) -> ProbabilisticTensorDictModule | None:
    """The actor's TanhNormal sampling module if the actor is ``[population, sampler]``, else None."""
    if not isinstance(actor, ProbabilisticTensorDictSequential) or len(actor.module) != 2:
        return None
    first, sampler = actor.module
    if first is not population or not isinstance(sampler, ProbabilisticTensorDictModule):
        return None
    if (
        sampler.distribution_class is not TanhNormal
        or TanhNormalMath.from_kwargs(sampler.distribution_kwargs) is None
    ):
        return None
    if list(sampler.dist_keys) != ["loc", "scale"] or not set(sampler.in_keys) <= set(population.out_keys):
        return None
    return sampler
