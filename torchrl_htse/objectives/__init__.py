"""Losses of the trajectory embedding model (paper section III-A, Eq. (2)-(5)).

* :class:`TrajectoryEmbeddingLoss`, the TorchRL ``LossModule`` of Eq. (5);
* its terms as tensor functions: :func:`trajectory_contrastive_loss` (Eq. (2)),
  :func:`behavior_cloning_loss` (Eq. (3)), :func:`kl_to_standard_normal` and
  :func:`gaussian_reconstruction_loss` (the ELBO);
* :func:`trajectory_distance`, the paper's distance between trajectories.

The baselines' losses live with their baselines (:mod:`torchrl_htse.baselines.dvd`).
"""

from __future__ import annotations

from torchrl_htse.objectives._embedding_loss import TrajectoryEmbeddingLoss
from torchrl_htse.objectives._functional import (
    behavior_cloning_loss,
    gaussian_reconstruction_loss,
    kl_to_standard_normal,
    trajectory_contrastive_loss,
    trajectory_distance,
)

__all__ = [
    "TrajectoryEmbeddingLoss",
    "behavior_cloning_loss",
    "gaussian_reconstruction_loss",
    "kl_to_standard_normal",
    "trajectory_contrastive_loss",
    "trajectory_distance",
]
