"""A sampling actor whose log-probabilities are the ones a PPO loss recomputes from the stored actions."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import InteractionType, interaction_type
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_htse.modules._tanh_normal import TanhNormalMath

__all__ = ["LOC_BOUND", "ReplayScoredActor", "tanh_normal_kwargs"]

#: Bound on the pre-tanh location of every TanhNormal policy here (``loc = b * tanh(loc_raw / b)``).
#: ``tanh(5) = 0.9999``, full speed for any practical purpose, while a sample must still lie 2.25
#: scales beyond the location to reach float32's ``tanh`` saturation at ``atanh(1 - 1e-6) = 7.25``.
LOC_BOUND: float = 5.0


def tanh_normal_kwargs(low, high) -> dict:
    """``distribution_kwargs`` of a TanhNormal on ``[low, high]`` with its location bounded by :data:`LOC_BOUND`.

    Unbounded, a policy that wants full-speed actions drives its location past the saturation point,
    where the log-density of a stored action (scored at the clamped ``atanh``) becomes a spike that a
    change of the location by 0.01 moves by nats: PPO's ratios and gradients are then dominated by
    those samples. Bounded, the location stays where the density is smooth.

    Examples:
        >>> import torch
        >>> from torchrl.modules import TanhNormal
        >>> d = TanhNormal(torch.tensor([50.0]), torch.tensor([0.1]), **tanh_normal_kwargs(-1.0, 1.0))
        >>> round(d.loc.item(), 3), round(d.deterministic_sample.item(), 4)
        (5.0, 0.9999)
    """
    return {"low": low, "high": high, "tanh_loc": True, "upscale": LOC_BOUND}


class ReplayScoredActor(ProbabilisticActor):
    """A :class:`~torchrl.modules.ProbabilisticActor` that scores each action as it will be re-scored later.

    A ``TanhNormal`` actor scores its own samples with the Gaussian value that generated them. A PPO loss
    cannot: it only has the stored action and recovers the Gaussian value as ``atanh(action)``. Where
    ``tanh`` saturates in float32 (``|action|`` within about ``1e-6`` of the bound) that inverse is not the
    generating value, and the two log-probabilities of the same action under the same weights differ, by
    tens of nats for a policy that pushes full-speed actions. The importance ratio of those samples is then
    ``exp(tens)`` before any update: the clipped objective takes their unclipped, huge terms whenever the
    advantage has the other sign, and the update leaves the trust region. Use it with the bounded location
    of :func:`tanh_normal_kwargs`, which removes the density's spike at the clamped ``atanh`` that this
    actor alone leaves (what the two do to PPO's KL: docs/method.md).

    This actor samples as its parent does, then writes the log-probability recomputed from the written
    action by a fresh distribution (no cached pre-image), which is exactly what
    :class:`~torchrl.objectives.ClipPPOLoss` computes at the first epoch: the ratio starts at 1 for every
    sample. Arguments are those of :class:`~torchrl.modules.ProbabilisticActor`.

    With a TanhNormal (the policies here), sampling runs on plain tensors (:class:`TanhNormalMath`: the same
    draws, actions and log-probabilities as the distribution, without building it twice per call).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl.modules import TanhNormal
        >>> net = TensorDictModule(lambda obs: (obs + 9.0, torch.ones_like(obs)), ["observation"], ["loc", "scale"])
        >>> actor = ReplayScoredActor(net, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        ...                           return_log_prob=True)
        >>> td = TensorDict(observation=torch.zeros(1000, 1), batch_size=[1000])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     td = actor(td)
        >>> replayed = actor.get_dist(td).log_prob(td["action"])  # what the PPO loss computes
        >>> torch.equal(replayed, td["action_log_prob"])
        True
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        sampler = self.module[-1]
        plain = (
            sampler.distribution_class is TanhNormal
            and list(sampler.dist_keys) == ["loc", "scale"]
            and sampler.num_samples is None
            and sampler._generator is None
            and sampler._generator_key is None
        )
        #: the TanhNormal's math when sampling can skip the distribution object, else None
        self._tanh_normal = TanhNormalMath.from_kwargs(sampler.distribution_kwargs) if plain else None

    def forward(
        self, tensordict: TensorDictBase = None, tensordict_out: TensorDictBase | None = None, **kwargs
    ):
        sampler = self.module[-1]
        mode = interaction_type() or sampler.default_interaction_type
        plain_call = tensordict_out is None and not kwargs and tensordict is not None
        if self._tanh_normal is not None and plain_call:
            if mode is InteractionType.RANDOM and sampler.return_log_prob:
                return self._sample(tensordict)
            if mode is InteractionType.DETERMINISTIC:  # evaluations: the mean action, on plain tensors too
                return self._deterministic(tensordict)
        out = super().forward(tensordict, tensordict_out, **kwargs)
        sampler = self.module[-1]
        key = sampler.log_prob_key
        if key in out.keys(include_nested=True):
            dist = sampler.build_dist_from_params(out)
            (action_key,) = sampler.dist_sample_keys
            out.set(key, dist.log_prob(out.get(action_key).clone()))
        return out

    def _deterministic(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the networks, then writes ``TanhNormal.deterministic_sample`` (and its log-probability where the
        actor returns one) with :class:`TanhNormalMath`."""
        for module in self.module[:-1]:
            tensordict = module(tensordict)
        sampler, math = self.module[-1], self._tanh_normal
        loc_key, scale_key = sampler.in_keys
        location = math.location(tensordict.get(loc_key))
        action = math.squash(location)
        (action_key,) = sampler.dist_sample_keys
        tensordict.set(action_key, action)
        if sampler.return_log_prob:
            scale = tensordict.get(scale_key)
            tensordict.set(sampler.log_prob_key, math.log_prob(location, scale, *math.pre_image(action)))
        return tensordict

    def _sample(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the networks, then samples and scores a TanhNormal action with :class:`TanhNormalMath`."""
        for module in self.module[:-1]:
            tensordict = module(tensordict)
        sampler, math = self.module[-1], self._tanh_normal
        loc_key, scale_key = sampler.in_keys
        scale = tensordict.get(scale_key)
        location = math.location(tensordict.get(loc_key))
        action = math.sample(location, scale)
        (action_key,) = sampler.dist_sample_keys
        tensordict.set(action_key, action)
        tensordict.set(sampler.log_prob_key, math.log_prob(location, scale, *math.pre_image(action)))
        return tensordict
