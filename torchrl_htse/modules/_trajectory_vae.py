"""Trajectory encoder q_phi(z | tau), decoder p_theta(tau | z) and the VAE that ties them (paper Fig. 1, top)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.nn.utils import biased_softplus
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_htse._keys import OBSERVATION, RECONSTRUCTION, Z_LOC, Z_SCALE, Z
from torchrl_htse._validation import (
    check_finite,
    check_float_tensor,
    check_positive,
    check_positive_int,
    check_probability,
)
from torchrl_htse.modules._layout import read_per_trajectory, read_trajectories, write_per_trajectory

__all__ = ["TrajectoryDecoder", "TrajectoryEncoder", "TrajectoryVAE"]

_DETERMINISTIC_TYPES = (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)


def _check_trajectory_tensor(name: str, value: torch.Tensor, feature_dim: int, min_steps: int = 1) -> None:
    """A float tensor ``[*B, T, F]`` without NaN or inf (one reduction: it runs in every training step)."""
    check_float_tensor(name, value, finite=False)
    if value.ndim < 2 or value.shape[-1] != feature_dim or value.shape[-2] < min_steps:
        raise ValueError(
            f"{name} must have shape [*B, T, {feature_dim}] with T >= {min_steps}, got {tuple(value.shape)}"
        )
    check_finite(name, value)


class TrajectoryEncoder(TensorDictModuleBase):
    """Trajectory encoder q_phi(z | tau): a 2-layer bidirectional LSTM over ``s_0, ..., s_T``.

    The last layer's final hidden states of both directions (the forward one has read the whole trajectory
    up to ``s_T``, the backward one down to ``s_0``) go through a linear head to the mean ``z_loc`` and the
    standard deviation ``z_scale`` (a softplus, bounded below by ``min_scale``) of a diagonal Gaussian.

    Trajectories may be laid out with time as the last batch dimension (``batch_size [*B, T]``, observation
    ``[*B, T, F]``, as ``env.rollout`` gives) or with time inside the entry (``batch_size [*B]``, observation
    ``[*B, T, F]``). Outputs are per trajectory: ``[*B, d]``, broadcast along time in the first layout.

    Observations are used as given: normalise them upstream (e.g. with ``torchrl.envs.ObservationNorm``).

    Args:
        observation_dim: number of features ``F`` of one state.

    Keyword Args:
        z_dim: size ``d`` of the embedding (paper: 8).
        hidden_size: LSTM hidden size per direction.
        num_layers: number of stacked LSTM layers (paper: 2).
        min_scale: lower bound of ``z_scale``.
        observation_key: key of the states ``s_0..s_T``.
        z_loc_key: where the posterior mean is written.
        z_scale_key: where the posterior standard deviation is written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.modules import TrajectoryEncoder
        >>> encoder = TrajectoryEncoder(observation_dim=6, hidden_size=16)
        >>> td = TensorDict(observation=torch.randn(4, 51, 6), batch_size=[4, 51])
        >>> encoder(td)["z_loc"].shape, td["z_scale"].shape
        (torch.Size([4, 51, 8]), torch.Size([4, 51, 8]))
        >>> loc, scale = encoder.encode(torch.randn(4, 51, 6))
        >>> loc.shape
        torch.Size([4, 8])
    """

    def __init__(
        self,
        observation_dim: int,
        *,
        z_dim: int = 8,
        hidden_size: int = 64,
        num_layers: int = 2,
        min_scale: float = 1e-4,
        observation_key: NestedKey = OBSERVATION,
        z_loc_key: NestedKey = Z_LOC,
        z_scale_key: NestedKey = Z_SCALE,
    ) -> None:
        super().__init__()
        self.observation_dim = check_positive_int("observation_dim", observation_dim)
        self.z_dim = check_positive_int("z_dim", z_dim)
        check_positive_int("hidden_size", hidden_size)
        check_positive_int("num_layers", num_layers)
        check_positive("min_scale", min_scale)
        self.observation_key = observation_key
        self.z_loc_key = z_loc_key
        self.z_scale_key = z_scale_key
        self.in_keys = [observation_key]
        self.out_keys = [z_loc_key, z_scale_key]
        self.lstm = nn.LSTM(
            observation_dim, hidden_size, num_layers=num_layers, batch_first=True, bidirectional=True
        )
        self.head = nn.Linear(2 * hidden_size, 2 * z_dim)
        self.scale_mapping = biased_softplus(1.0, min_val=min_scale)

    def encode(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encodes trajectories ``[*B, T, F]`` into the posterior mean and standard deviation, ``[*B, d]`` each."""
        _check_trajectory_tensor("observation", observation, self.observation_dim)
        batch, (steps, features) = observation.shape[:-2], observation.shape[-2:]
        _, (hidden, _) = self.lstm(observation.reshape(-1, steps, features))
        # hidden: [num_layers * 2, N, H]; the last two rows are the last layer's forward and backward states.
        last = torch.cat([hidden[-2], hidden[-1]], dim=-1)
        loc, raw_scale = self.head(last).chunk(2, dim=-1)
        return loc.reshape(*batch, self.z_dim), self.scale_mapping(raw_scale).reshape(*batch, self.z_dim)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation, time_in_batch = read_trajectories(
            tensordict, self.observation_key, feature_dim=self.observation_dim
        )
        loc, scale = self.encode(observation)
        write_per_trajectory(tensordict, self.z_loc_key, loc, time_in_batch=time_in_batch)
        write_per_trajectory(tensordict, self.z_scale_key, scale, time_in_batch=time_in_batch)
        return tensordict


class TrajectoryDecoder(TensorDictModuleBase):
    """Trajectory decoder p_theta(tau | z): an LSTM cell that rolls out ``s_1_hat, ..., s_T_hat`` from ``(z, s_0)``.

    At step ``t`` the cell reads ``(z, x_t)`` and its previous state, and a linear head predicts the next state
    ``s_{t+1}_hat = x_t + head(h_t)`` (or ``head(h_t)`` with ``predict_delta=False``). ``x_0 = s_0``; after that
    ``x_t`` is the decoder's own prediction ``s_t_hat`` (autoregressive), or, with probability
    ``teacher_forcing`` per trajectory and step, the true ``s_t`` (teacher forcing, for training only).
    The written reconstruction is ``s_0, s_1_hat, ..., s_T_hat``, the same shape as the observations.

    In a tensordict whose time is a batch dimension, ``z`` is read at the first time step (it is one code per
    trajectory, broadcast along time by :class:`TrajectoryEncoder` and :class:`TrajectoryVAE`).

    Args:
        observation_dim: number of features ``F`` of one state.

    Keyword Args:
        z_dim: size ``d`` of the latent code.
        hidden_size: LSTM cell hidden size.
        teacher_forcing: probability in ``[0, 1]`` of feeding the true state instead of the prediction
            (``0``: fully autoregressive; ``1``: full teacher forcing). Settable as an attribute.
        predict_delta: predict the change of state rather than the state.
        observation_key: key of the states ``s_0..s_T`` (``s_0`` starts the rollout, the rest are the
            teacher-forcing targets).
        z_key: key of the latent code.
        reconstruction_key: where the decoded trajectory is written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.modules import TrajectoryDecoder
        >>> decoder = TrajectoryDecoder(observation_dim=6, hidden_size=16)
        >>> td = TensorDict(observation=torch.randn(4, 51, 6), z=torch.randn(4, 8), batch_size=[4])
        >>> decoder(td)["reconstruction"].shape
        torch.Size([4, 51, 6])
        >>> decoder.rollout(torch.randn(4, 8), torch.randn(4, 6), steps=20).shape  # s_1..s_20 from z and s_0
        torch.Size([4, 20, 6])
    """

    def __init__(
        self,
        observation_dim: int,
        *,
        z_dim: int = 8,
        hidden_size: int = 64,
        teacher_forcing: float = 0.0,
        predict_delta: bool = True,
        observation_key: NestedKey = OBSERVATION,
        z_key: NestedKey = Z,
        reconstruction_key: NestedKey = RECONSTRUCTION,
    ) -> None:
        super().__init__()
        self.observation_dim = check_positive_int("observation_dim", observation_dim)
        self.z_dim = check_positive_int("z_dim", z_dim)
        check_positive_int("hidden_size", hidden_size)
        self.teacher_forcing = teacher_forcing
        self.predict_delta = bool(predict_delta)
        self.observation_key = observation_key
        self.z_key = z_key
        self.reconstruction_key = reconstruction_key
        self.in_keys = [observation_key, z_key]
        self.out_keys = [reconstruction_key]
        self.cell = nn.LSTMCell(z_dim + observation_dim, hidden_size)
        self.head = nn.Linear(hidden_size, observation_dim)

    @property
    def teacher_forcing(self) -> float:
        return self._teacher_forcing

    @teacher_forcing.setter
    def teacher_forcing(self, value: float) -> None:
        self._teacher_forcing = check_probability("teacher_forcing", value)

    def rollout(
        self,
        z: torch.Tensor,
        initial_observation: torch.Tensor,
        steps: int,
        *,
        targets: torch.Tensor | None = None,
        teacher_forcing: float | None = None,
    ) -> torch.Tensor:
        """Decodes ``steps`` states after ``s_0``.

        Args:
            z: latent codes ``[*B, d]``.
            initial_observation: ``s_0``, ``[*B, F]``.
            steps: number of states to generate (``T``).

        Keyword Args:
            targets: true ``s_1..s_T``, ``[*B, T, F]``; needed when teacher forcing is used.
            teacher_forcing: overrides the module's ``teacher_forcing`` for this call.

        Returns:
            ``s_1_hat..s_T_hat``, ``[*B, T, F]``.
        """
        check_positive_int("steps", steps)
        teacher_forcing = (
            self.teacher_forcing
            if teacher_forcing is None
            else check_probability("teacher_forcing", teacher_forcing)
        )
        check_float_tensor("z", z)
        check_float_tensor("initial_observation", initial_observation)
        if targets is not None:
            check_float_tensor("targets", targets)
        if z.ndim < 1 or z.shape[-1] != self.z_dim:
            raise ValueError(f"z must have shape [*B, {self.z_dim}], got {tuple(z.shape)}")
        batch = z.shape[:-1]
        if initial_observation.shape != (*batch, self.observation_dim):
            raise ValueError(
                f"initial_observation must have shape {(*batch, self.observation_dim)} to match z, "
                f"got {tuple(initial_observation.shape)}"
            )
        if targets is not None and targets.shape != (*batch, steps, self.observation_dim):
            raise ValueError(
                f"targets must have shape {(*batch, steps, self.observation_dim)}, got {tuple(targets.shape)}"
            )
        if teacher_forcing > 0 and targets is None:
            raise ValueError("targets must be given when teacher_forcing > 0")
        z = z.reshape(-1, self.z_dim)
        x = initial_observation.reshape(-1, self.observation_dim)
        if targets is not None:
            targets = targets.reshape(-1, steps, self.observation_dim)
        state = None
        predictions = []
        for t in range(steps):
            if t > 0 and teacher_forcing > 0:
                truth = targets[:, t - 1]
                if teacher_forcing >= 1:
                    x = truth
                else:
                    use_truth = torch.rand(x.shape[0], 1, device=x.device) < teacher_forcing
                    x = torch.where(use_truth, truth, x)
            state = self.cell(torch.cat([z, x], dim=-1), state)
            out = self.head(state[0])
            x = x + out if self.predict_delta else out
            predictions.append(x)
        return torch.stack(predictions, dim=-2).reshape(*batch, steps, self.observation_dim)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation, time_in_batch = read_trajectories(
            tensordict, self.observation_key, feature_dim=self.observation_dim, min_steps=2
        )
        z = read_per_trajectory(tensordict, self.z_key, time_in_batch=time_in_batch)
        decoded = self.rollout(
            z,
            observation[..., 0, :],
            observation.shape[-2] - 1,
            targets=observation[..., 1:, :] if self.teacher_forcing > 0 else None,
        )
        tensordict.set(self.reconstruction_key, torch.cat([observation[..., :1, :], decoded], dim=-2))
        return tensordict


class TrajectoryVAE(TensorDictModuleBase):
    """The trajectory VAE of paper Fig. 1 (top): encoder q_phi(z | tau), a sample of z, decoder p_theta(tau | z).

    Calling it on a trajectory tensordict writes ``z_loc``, ``z_scale``, ``z`` and ``reconstruction``.
    ``z`` is a reparameterised sample ``z_loc + z_scale * eps``, or ``z_loc`` itself under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` (or MODE / MEAN).
    :meth:`embed` gives the deterministic embedding (the posterior mean) that selection uses.

    Args:
        encoder: the trajectory encoder.
        decoder: the trajectory decoder; its ``z_dim``, ``observation_dim`` and ``observation_key`` must match
            the encoder's.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.modules import TrajectoryVAE
        >>> vae = TrajectoryVAE.from_dims(observation_dim=6, hidden_size=16)
        >>> td = TensorDict(observation=torch.randn(4, 51, 6), batch_size=[4, 51])
        >>> out = vae(td)
        >>> out["z"].shape, out["reconstruction"].shape
        (torch.Size([4, 51, 8]), torch.Size([4, 51, 6]))
        >>> vae.embed(td).shape
        torch.Size([4, 8])
    """

    def __init__(self, encoder: TrajectoryEncoder, decoder: TrajectoryDecoder) -> None:
        super().__init__()
        if not isinstance(encoder, TrajectoryEncoder):
            raise TypeError(f"encoder must be a TrajectoryEncoder, got {type(encoder).__name__}")
        if not isinstance(decoder, TrajectoryDecoder):
            raise TypeError(f"decoder must be a TrajectoryDecoder, got {type(decoder).__name__}")
        for attribute in ("z_dim", "observation_dim", "observation_key"):
            if getattr(encoder, attribute) != getattr(decoder, attribute):
                raise ValueError(
                    f"decoder.{attribute} ({getattr(decoder, attribute)!r}) must equal encoder.{attribute} "
                    f"({getattr(encoder, attribute)!r})"
                )
        self.encoder = encoder
        self.decoder = decoder
        self.in_keys = list(encoder.in_keys)
        self.out_keys = [*encoder.out_keys, decoder.z_key, *decoder.out_keys]

    @classmethod
    def from_dims(
        cls,
        observation_dim: int,
        *,
        z_dim: int = 8,
        hidden_size: int = 64,
        teacher_forcing: float = 0.0,
        observation_key: NestedKey = OBSERVATION,
        z_loc_key: NestedKey = Z_LOC,
        z_scale_key: NestedKey = Z_SCALE,
        z_key: NestedKey = Z,
        reconstruction_key: NestedKey = RECONSTRUCTION,
    ) -> TrajectoryVAE:
        """Builds the paper's encoder (2-layer biLSTM) and decoder (LSTM cell) with one hidden size."""
        encoder = TrajectoryEncoder(
            observation_dim,
            z_dim=z_dim,
            hidden_size=hidden_size,
            observation_key=observation_key,
            z_loc_key=z_loc_key,
            z_scale_key=z_scale_key,
        )
        decoder = TrajectoryDecoder(
            observation_dim,
            z_dim=z_dim,
            hidden_size=hidden_size,
            teacher_forcing=teacher_forcing,
            observation_key=observation_key,
            z_key=z_key,
            reconstruction_key=reconstruction_key,
        )
        return cls(encoder, decoder)

    @property
    def z_dim(self) -> int:
        return self.encoder.z_dim

    @property
    def observation_dim(self) -> int:
        return self.encoder.observation_dim

    def embed(self, trajectories: TensorDictBase | torch.Tensor) -> torch.Tensor:
        """The deterministic embedding q_phi(tau) (posterior mean), one ``[d]`` vector per trajectory.

        Args:
            trajectories: a trajectory tensordict (either layout, see :class:`TrajectoryEncoder`) or an
                observation tensor ``[*B, T, F]``.

        Returns:
            ``[*B, d]``. Gradients flow; wrap in ``torch.no_grad()`` for selection.
        """
        if isinstance(trajectories, TensorDictBase):
            trajectories = read_trajectories(
                trajectories, self.encoder.observation_key, feature_dim=self.observation_dim
            ).value
        return self.encoder.encode(trajectories)[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        _, time_in_batch = read_trajectories(
            tensordict, self.encoder.observation_key, feature_dim=self.observation_dim, min_steps=2
        )
        self.encoder(tensordict)
        loc = read_per_trajectory(tensordict, self.encoder.z_loc_key, time_in_batch=time_in_batch)
        if exploration_type() in _DETERMINISTIC_TYPES:
            z = loc
        else:
            scale = read_per_trajectory(tensordict, self.encoder.z_scale_key, time_in_batch=time_in_batch)
            z = loc + scale * torch.randn_like(loc)
        write_per_trajectory(tensordict, self.decoder.z_key, z, time_in_batch=time_in_batch)
        return self.decoder(tensordict)
