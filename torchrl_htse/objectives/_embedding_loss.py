"""TrajectoryEmbeddingLoss: ELBO + contrastive constraint + behaviour cloning, Eq. (5)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from torchrl_htse._keys import ACTION, OBSERVATION, POSITION
from torchrl_htse._validation import check_non_negative, check_positive
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.modules._layout import read_trajectories
from torchrl_htse.objectives._functional import (
    behavior_cloning_loss,
    gaussian_reconstruction_loss,
    kl_to_standard_normal,
    trajectory_contrastive_loss,
    trajectory_distance,
)

__all__ = ["TrajectoryEmbeddingLoss"]


class TrajectoryEmbeddingLoss(LossModule):
    """The trajectory embedding model's loss, Eq. (5): ELBO, contrastive constraint and behaviour cloning.

    Eq. (5) maximises ``E_q[log p_theta(tau | z)] - KL(q_phi(z | tau) || p(z)) - alpha l_phi - L_BC``.
    This module returns its negation as four separately logged entries, **each already multiplied by its
    weight**, so the quantity to minimise is their plain sum (TorchRL's convention for ``loss_*`` entries)::

        out = loss(batch)
        total = out["loss_reconstruction"] + out["loss_kl"] + out["loss_contrastive"] + out["loss_bc"]

    * ``loss_reconstruction = reconstruction_coef * mean_tau sum_{t=1..T} 1/2 ||s_hat_t - s_t||^2``: the negative
      log-likelihood of a unit-variance Gaussian decoder (up to a constant), ``z`` a reparameterised sample of
      q_phi(z | tau), ``s_hat`` the decoder's rollout from ``(z, s_0)`` (teacher forcing as the decoder is set);
    * ``loss_kl = kl_coef * mean_tau KL(q_phi(z | tau) || N(0, I))``;
    * ``loss_contrastive = contrastive_coef * l_phi`` (Eq. (2), alpha = ``contrastive_coef``, paper: 2) on the
      posterior means, positives and negatives chosen by :func:`trajectory_distance` of the positions, over the
      whole batch (at least 3 trajectories);
    * ``loss_bc = bc_coef * L_BC`` (Eq. (3)) on every ``(s_t, a_t)`` of the batch, with the **deterministic
      action** of the actor (the TanhNormal's ``tanh``-squashed location), given the trajectory's sampled ``z``.
      The squared error of Eq. (3) is used as written rather than a log-likelihood: it stays finite for dataset
      actions on the bounds ``[low, high]`` and leaves the actor's ``scale`` to the later RL training.

    Also returned, detached, for logging: ``kl`` (unweighted, nats per trajectory) and ``reconstruction_mse``
    (mean squared error per predicted state feature).

    The batch is a trajectory tensordict, either ``[*B, T + 1]`` with time as the last batch dimension or
    ``[*B]`` with ``[*B, T + 1, ...]`` entries; all leading dimensions are flattened into one batch of
    trajectories. It must hold the observations ``s_0..s_T``, the positions and the actions
    (keys set by :meth:`set_keys`). The VAE and actor are used as tensor functions, so their own keys do not
    matter here.

    Args:
        vae: the trajectory VAE (encoder and decoder).
        actor: the z-aligned policy; its ``observation_dim`` and ``z_dim`` must match the VAE's.

    Keyword Args:
        reconstruction_coef: weight of the reconstruction term.
        kl_coef: weight of the KL term.
        contrastive_coef: alpha of Eq. (5), weight of the contrastive term (paper: 2).
        bc_coef: weight of the behaviour-cloning term.
        temperature: lambda of Eq. (2), read as a softmax temperature (paper: 0.07; see
            :func:`trajectory_contrastive_loss`).
        bc_through_encoder: let the BC loss train the encoder through ``z`` (the joint objective of Eq. (4));
            ``False`` detaches ``z`` so that BC trains the actor only.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
        >>> from torchrl_htse.objectives import TrajectoryEmbeddingLoss
        >>> vae = TrajectoryVAE.from_dims(observation_dim=6, hidden_size=16)
        >>> actor = ZConditionedActor(observation_dim=6, action_dim=2)
        >>> loss = TrajectoryEmbeddingLoss(vae, actor)
        >>> batch = TensorDict(
        ...     observation=torch.randn(8, 51, 6), position=torch.randn(8, 51, 2),
        ...     action=torch.rand(8, 51, 2) * 2 - 1, batch_size=[8, 51])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_bc', 'loss_contrastive', 'loss_kl', 'loss_reconstruction']
        >>> total = sum(out[k] for k in out.keys() if k.startswith("loss_"))
        >>> total.backward()
        >>> loss.set_keys(position=("next", "position"))  # read the positions from elsewhere
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the trajectory batch read by the loss.

        Attributes:
            observation: states ``s_0..s_T``, ``[..., T + 1, F]``.
            position: positions used by the trajectory distance, ``[..., T + 1, P]``.
            action: actions taken at ``s_0..s_T``, ``[..., T + 1, A]``.
        """

        observation: NestedKey = OBSERVATION
        position: NestedKey = POSITION
        action: NestedKey = ACTION

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_reconstruction", "loss_kl", "loss_contrastive", "loss_bc", "kl", "reconstruction_mse"]

    def __init__(
        self,
        vae: TrajectoryVAE,
        actor: ZConditionedActor,
        *,
        reconstruction_coef: float = 1.0,
        kl_coef: float = 1.0,
        contrastive_coef: float = 2.0,
        bc_coef: float = 1.0,
        temperature: float = 0.07,
        bc_through_encoder: bool = True,
    ) -> None:
        if not isinstance(vae, TrajectoryVAE):
            raise TypeError(f"vae must be a TrajectoryVAE, got {type(vae).__name__}")
        if not isinstance(actor, ZConditionedActor):
            raise TypeError(f"actor must be a ZConditionedActor, got {type(actor).__name__}")
        if actor.observation_dim != vae.observation_dim:
            raise ValueError(
                f"actor.observation_dim ({actor.observation_dim}) must equal vae.observation_dim ({vae.observation_dim})"
            )
        if actor.z_dim != vae.z_dim:
            raise ValueError(f"actor.z_dim ({actor.z_dim}) must equal vae.z_dim ({vae.z_dim})")
        super().__init__()
        self.vae = vae
        self.actor = actor
        self.reconstruction_coef = check_non_negative("reconstruction_coef", reconstruction_coef)
        self.kl_coef = check_non_negative("kl_coef", kl_coef)
        self.contrastive_coef = check_non_negative("contrastive_coef", contrastive_coef)
        self.bc_coef = check_non_negative("bc_coef", bc_coef)
        self.temperature = check_positive("temperature", temperature)
        self.bc_through_encoder = bool(bc_through_encoder)

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.observation, keys.position, keys.action]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator: nothing to forward the keys to.
        pass

    def _read(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        keys = self.tensor_keys
        observation, _ = read_trajectories(
            tensordict, keys.observation, feature_dim=self.vae.observation_dim, min_steps=2
        )
        position, _ = read_trajectories(tensordict, keys.position)
        action, _ = read_trajectories(tensordict, keys.action, feature_dim=self.actor.action_dim)
        for name, value in ((keys.position, position), (keys.action, action)):
            if value.shape[:-1] != observation.shape[:-1]:
                raise ValueError(
                    f"entry {name!r} has batch and time shape {tuple(value.shape[:-1])} but the observations "
                    f"{keys.observation!r} have {tuple(observation.shape[:-1])}: they must be equal"
                )
        steps = observation.shape[-2]
        return (
            observation.reshape(-1, steps, observation.shape[-1]),
            position.reshape(-1, steps, position.shape[-1]),
            action.reshape(-1, steps, action.shape[-1]),
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the four weighted loss terms of Eq. (5) and two diagnostics on a trajectory batch."""
        observation, position, action = self._read(tensordict)
        num_trajectories, steps = observation.shape[:2]
        if num_trajectories < 3:
            raise ValueError(
                f"the batch must hold at least 3 trajectories for the contrastive term, got {num_trajectories}"
            )
        loc, scale = self.vae.encoder.encode(observation)
        z = loc + scale * torch.randn_like(loc)

        targets = observation[:, 1:]
        reconstruction = self.vae.decoder.rollout(z, observation[:, 0], steps - 1, targets=targets)
        reconstruction_nll = gaussian_reconstruction_loss(reconstruction, targets).mean()
        kl = kl_to_standard_normal(loc, scale).mean()

        distances = trajectory_distance(position, position, pairwise=True)
        contrastive = trajectory_contrastive_loss(loc, distances, temperature=self.temperature)

        z_bc = z if self.bc_through_encoder else z.detach()
        actor_input = TensorDict(
            {
                self.actor.observation_key: observation,
                self.actor.z_key: z_bc.unsqueeze(1).expand(num_trajectories, steps, z.shape[-1]),
            },
            batch_size=[num_trajectories, steps],
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            predicted_action = self.actor(actor_input).get(self.actor.action_key)
        bc = behavior_cloning_loss(predicted_action, action)

        return TensorDict(
            {
                "loss_reconstruction": self.reconstruction_coef * reconstruction_nll,
                "loss_kl": self.kl_coef * kl,
                "loss_contrastive": self.contrastive_coef * contrastive,
                "loss_bc": self.bc_coef * bc,
                "kl": kl.detach(),
                "reconstruction_mse": (reconstruction.detach() - targets).pow(2).mean(),
            },
            batch_size=[],
        )
