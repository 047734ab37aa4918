"""The z-aligned policy pi_psi(s, z) and its per-agent clones with z fixed (paper Fig. 1 bottom, Fig. 2)."""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from torchrl_htse._keys import ACTION, OBSERVATION, Z
from torchrl_htse._validation import check_float_tensor, check_positive_int
from torchrl_htse.modules._replay_scored_actor import ReplayScoredActor, tanh_normal_kwargs
from torchrl_htse.modules._scale import normal_param_extractor

__all__ = ["ZConditionedActor"]


class _ZConditionedNet(nn.Module):
    """MLP on ``cat(observation, z)`` -> ``(loc, scale)`` of the action distribution."""

    def __init__(
        self,
        observation_dim: int,
        z_dim: int,
        action_dim: int,
        num_cells: Sequence[int],
        activation_class: type[nn.Module],
        max_scale: float | None = None,
    ) -> None:
        super().__init__()
        self.mlp = MLP(
            in_features=observation_dim + z_dim,
            out_features=2 * action_dim,
            num_cells=list(num_cells),
            activation_class=activation_class,
        )
        self.extractor = normal_param_extractor(max_scale)
        self.observation_dim, self.z_dim = observation_dim, z_dim

    def forward(self, observation: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)`` of ``cat(observation, z)``; refuses integer inputs and NaN or inf in them."""
        check_float_tensor("observation", observation)
        check_float_tensor("z", z)
        return self.params(observation, z)

    def params(self, observation: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)`` without the value checks: callable under ``torch.vmap`` (a clone's population)."""
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(
                f"observation must have {self.observation_dim} features (the policy's observation_dim), got "
                f"shape {tuple(observation.shape)}"
            )
        if z.shape[-1] != self.z_dim:
            raise ValueError(
                f"z must have {self.z_dim} entries (the policy's z_dim), got shape {tuple(z.shape)}"
            )
        return self.extractor(self.mlp(observation, z))


def _set_constant_scale(net: _ZConditionedNet, action_dim: int, scale: float) -> None:
    """Make ``net``'s scale output the constant ``scale``: zero the scale rows of the last layer, set their bias."""
    if not scale > 0:
        raise ValueError(f"exploration_scale must be > 0, got {scale!r}")
    max_scale = getattr(net.extractor, "max_scale", None)
    if max_scale is not None and not scale < max_scale:
        raise ValueError(f"exploration_scale must be < the policy's max_scale = {max_scale}, got {scale!r}")
    last = [m for m in net.mlp.modules() if isinstance(m, nn.Linear)][-1]
    low, high = torch.tensor([-20.0]), torch.tensor([20.0])
    for _ in range(60):  # bisection on the extractor's increasing map from raw output to scale
        mid = (low + high) / 2
        _, mapped = net.extractor(torch.cat([torch.zeros_like(mid), mid]))
        low, high = (mid, high) if mapped < scale else (low, mid)
    with torch.no_grad():
        last.weight[action_dim:] = 0.0
        last.bias[action_dim:] = (low + high) / 2


class _FixedZNet(nn.Module):
    """A z-conditioned network with its ``z`` held as a buffer: reads the observation only.

    ``z`` is a buffer (not a parameter): it is stacked with the weights by ``TensorDict.from_modules`` and
    travels with them under ``torch.vmap``, but an optimiser over ``parameters()`` never changes it.
    """

    def __init__(self, net: _ZConditionedNet, z: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("z", z)

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.z.expand(*observation.shape[:-1], self.z.shape[-1])
        # vmapped over the population, where a data-dependent check cannot run: the learner checks the batches
        return self.net.params(observation, z)


class ZConditionedActor(ProbabilisticActor):
    """The z-aligned policy pi_psi(s, z): a TanhNormal ``ProbabilisticActor`` that reads a state and a code ``z``.

    An MLP maps ``cat(observation, z)`` to the ``loc`` and ``scale`` of a TanhNormal over the box
    ``[low, high]^action_dim``. It is trained by behaviour cloning on the dataset trajectories whose embedding
    is ``z`` (:class:`~torchrl_htse.objectives.TrajectoryEmbeddingLoss`); :meth:`clone_with_fixed_z` then gives
    each agent of the population its own plain actor, the paper's "clone the z-aligned policy weights".

    Args:
        observation_dim: number of state features.
        action_dim: number of action dimensions.

    Keyword Args:
        z_dim: size of the latent code.
        num_cells: hidden layer widths of the MLP.
        activation_class: activation of the MLP.
        low: lower action bound.
        high: upper action bound.
        observation_key: key of the state.
        z_key: key of the latent code.
        action_key: where the action is written.
        loc_key: where the distribution's ``loc`` is written.
        scale_key: where the distribution's ``scale`` is written.
        return_log_prob: also write the action's log-probability (``action_log_prob``), as PPO needs.
        max_scale: ceiling on the action-noise scale (:class:`~torchrl_htse.modules.CappedNormalParamExtractor`),
            kept by every clone; ``None``: none.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl_htse.modules import ZConditionedActor
        >>> actor = ZConditionedActor(observation_dim=6, action_dim=2)
        >>> td = TensorDict(observation=torch.randn(5, 6), z=torch.randn(5, 8), batch_size=[5])
        >>> actor(td)["action"].shape
        torch.Size([5, 2])
        >>> agent = actor.clone_with_fixed_z(torch.randn(8))  # one population member: reads the state only
        >>> agent.in_keys
        ['observation']
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     agent(TensorDict(observation=torch.randn(5, 6), batch_size=[5]))["action"].shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        z_dim: int = 8,
        num_cells: Sequence[int] = (64, 64),
        activation_class: type[nn.Module] = nn.Tanh,
        low: float = -1.0,
        high: float = 1.0,
        observation_key: NestedKey = OBSERVATION,
        z_key: NestedKey = Z,
        action_key: NestedKey = ACTION,
        loc_key: NestedKey = "loc",
        scale_key: NestedKey = "scale",
        return_log_prob: bool = False,
        max_scale: float | None = None,
    ) -> None:
        check_positive_int("observation_dim", observation_dim)
        check_positive_int("action_dim", action_dim)
        check_positive_int("z_dim", z_dim)
        if isinstance(num_cells, int) or not all(isinstance(c, int) and c > 0 for c in num_cells):
            raise ValueError(f"num_cells must be a sequence of positive ints, got {num_cells!r}")
        if not float(low) < float(high):
            raise ValueError(f"low must be < high, got low={low!r}, high={high!r}")
        net = _ZConditionedNet(observation_dim, z_dim, action_dim, num_cells, activation_class, max_scale)
        module = TensorDictModule(net, in_keys=[observation_key, z_key], out_keys=[loc_key, scale_key])
        super().__init__(
            module,
            in_keys=[loc_key, scale_key],
            out_keys=[action_key],
            spec=Bounded(low, high, shape=(action_dim,)),
            distribution_class=TanhNormal,
            distribution_kwargs=tanh_normal_kwargs(float(low), float(high)),
            return_log_prob=return_log_prob,
        )
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.z_dim = z_dim
        self.observation_key = observation_key
        self.z_key = z_key
        self.action_key = action_key
        self.loc_key = loc_key
        self.scale_key = scale_key
        self.low = float(low)
        self.high = float(high)
        self.return_log_prob = return_log_prob

    def clone_with_fixed_z(
        self,
        z: torch.Tensor,
        *,
        return_log_prob: bool | None = None,
        exploration_scale: float | None = None,
    ) -> ProbabilisticActor:
        """A plain per-agent actor: a copy of this actor's weights with ``z`` fixed; it reads the state only.

        The copy shares nothing with this actor. Its ``(loc, scale)`` network is ``agent.module[0]``; its
        parameters and its ``z`` (a buffer) stack with other agents' via ``TensorDict.from_modules`` for one
        vmapped call over the population (vmap the network, sample outside).

        Args:
            z: the agent's code, shape ``[z_dim]``.

        Keyword Args:
            return_log_prob: whether the clone writes ``action_log_prob``; defaults to this actor's setting.
            exploration_scale: if given, the clone's ``scale`` starts as this constant (state-independent,
                still trainable through the scale head's bias) instead of the cloned head's output.
                Behaviour cloning fits only the deterministic action, so the cloned scale is whatever the
                head happens to give (about 1 before the tanh, which drowns the cloned behaviour in noise
                when RL fine-tuning starts); a smaller constant lets PPO refine the behaviour it was given.

        Returns:
            A ``ProbabilisticActor`` with ``in_keys == [observation_key]`` and the same output keys.
        """
        if not isinstance(z, torch.Tensor):
            raise TypeError(f"z must be a torch.Tensor, got {type(z).__name__}")
        if z.shape != (self.z_dim,):
            raise ValueError(f"z must have shape ({self.z_dim},), got {tuple(z.shape)}")
        net = copy.deepcopy(self.module[0].module)
        if exploration_scale is not None:
            _set_constant_scale(net, self.action_dim, exploration_scale)
        fixed = _FixedZNet(net, z.detach().clone().to(next(net.parameters()).dtype))
        module = TensorDictModule(
            fixed, in_keys=[self.observation_key], out_keys=[self.loc_key, self.scale_key]
        )
        return ReplayScoredActor(
            module,
            in_keys=[self.loc_key, self.scale_key],
            out_keys=[self.action_key],
            spec=Bounded(self.low, self.high, shape=(self.action_dim,)),
            distribution_class=TanhNormal,
            distribution_kwargs=tanh_normal_kwargs(self.low, self.high),
            return_log_prob=self.return_log_prob if return_log_prob is None else return_log_prob,
        )
