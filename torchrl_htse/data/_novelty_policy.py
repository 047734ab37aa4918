"""The novelty-seeking data policy: PPO rewarded by how far its trajectories are from the dataset's."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_htse._keys import DONE, NEXT, OBSERVATION, POSITION, REWARD
from torchrl_htse._validation import check_non_negative, check_positive, check_positive_int
from torchrl_htse.data._dataset import TrajectoryDataset
from torchrl_htse.data._windows import window_starts
from torchrl_htse.modules import ReplayScoredActor, tanh_normal_kwargs
from torchrl_htse.objectives import trajectory_distance

__all__ = ["NoveltySearchPolicy"]


class NoveltySearchPolicy:
    """The data policy of paper section III-A: a PPO agent rewarded for trajectories unlike the dataset's.

    Each :meth:`step` rolls the policy out on ``env`` (stochastic actions, ``rollout_steps`` steps), cuts the
    rollout into the dataset's windows, and scores every window against the dataset as it was before
    (:func:`~torchrl_htse.data.trajectory_novelty`: the mean trajectory distance to its ``k`` nearest
    stored windows). The score is handed out per step: the action at window step ``j`` earns the mean
    distance, over those ``k`` neighbours, between the position it leads to and theirs at step ``j + 1``,
    so the rewards of a window sum to its novelty (up to the ``s_0`` term no action of the window caused).
    Steps outside every window earn 0. The windows are then added to the dataset and the actor and critic
    take ``epochs`` epochs of PPO (clipped objective, GAE, normalised advantages) on the rollout.
    With ``within_batch=False`` the first step, on an empty dataset, only fills it.

    Args:
        env: a batched TorchRL environment writing ``observation_key`` and ``position_key``.
        dataset: the trajectory dataset to fill (its ``window`` and ``stride`` define the windows).

    Keyword Args:
        rollout_steps: steps per environment per :meth:`step` (e.g. the episode length).
        k: neighbours of the novelty score.
        num_cells: hidden widths of the actor's and critic's MLPs.
        lr: Adam learning rate.
        epochs: PPO epochs per step.
        minibatch_size: PPO minibatch size (frames).
        gamma: discount.
        lmbda: GAE lambda.
        clip_epsilon: PPO clipping.
        entropy_coef: PPO entropy bonus.
        observation_key: the policy's input.
        position_key: the positions compared by the trajectory distance.
        within_batch: also count the rollout's other windows as neighbours (novelty search's "archive and
            population"), so that copies doing the same thing are not novel either. ``False``: the dataset
            only, as the paper words it. ``True`` covers more of the arena, with fewer episodes past
            POINT's wall (``benchmarks/results/novelty_coverage.json``).

    Examples:
        >>> from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset
        >>> from torchrl_htse.envs import PointEnv
        >>> dataset = TrajectoryDataset(window=50, capacity=10_000)
        >>> policy = NoveltySearchPolicy(PointEnv(8, seed=0), dataset, rollout_steps=200)
        >>> stats = [policy.step() for _ in range(2)]
        >>> stats[-1]["frames"], stats[-1]["dataset_size"]
        (1600, 48)
    """

    def __init__(
        self,
        env: EnvBase,
        dataset: TrajectoryDataset,
        *,
        rollout_steps: int = 200,
        k: int = 10,
        num_cells: Sequence[int] = (64, 64),
        lr: float = 3e-4,
        epochs: int = 4,
        minibatch_size: int = 1024,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        clip_epsilon: float = 0.2,
        entropy_coef: float = 1e-3,
        observation_key: NestedKey = OBSERVATION,
        position_key: NestedKey = POSITION,
        within_batch: bool = True,
    ) -> None:
        if not isinstance(dataset, TrajectoryDataset):
            raise TypeError(f"dataset must be a TrajectoryDataset, got {type(dataset).__name__}")
        if position_key not in dataset.keys:
            raise ValueError(
                f"position_key={position_key!r} must be one of the dataset's keys {dataset.keys}"
            )
        for key in (observation_key, position_key):
            if key not in env.observation_spec.keys(True):
                raise ValueError(
                    f"env does not write {key!r} (observation_spec keys: {list(env.observation_spec.keys(True))})"
                )
        self.env = env
        self.dataset = dataset
        self.rollout_steps = check_positive_int("rollout_steps", rollout_steps)
        self.k = check_positive_int("k", k)
        self.epochs = check_positive_int("epochs", epochs)
        self.minibatch_size = check_positive_int("minibatch_size", minibatch_size)
        check_positive("lr", lr)
        self.observation_key = observation_key
        self.position_key = position_key
        self.within_batch = bool(within_batch)

        observation_dim = env.observation_spec[observation_key].shape[-1]
        action_spec = env.full_action_spec_unbatched[env.action_key]
        action_dim = action_spec.shape[-1]
        actor_net = nn.Sequential(
            MLP(in_features=observation_dim, out_features=2 * action_dim, num_cells=list(num_cells)),
            NormalParamExtractor(),
        )
        self.actor = ReplayScoredActor(
            TensorDictModule(actor_net, in_keys=[observation_key], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=action_spec,
            distribution_class=TanhNormal,
            distribution_kwargs=tanh_normal_kwargs(action_spec.space.low, action_spec.space.high),
            return_log_prob=True,
        )
        self.critic = ValueOperator(
            MLP(in_features=observation_dim, out_features=1, num_cells=list(num_cells)),
            in_keys=[observation_key],
        )
        self.advantage = GAE(
            gamma=check_non_negative("gamma", gamma),
            lmbda=check_non_negative("lmbda", lmbda),
            value_network=self.critic,
            average_gae=False,
        )
        self.loss = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=check_positive("clip_epsilon", clip_epsilon),
            entropy_coeff=check_non_negative("entropy_coef", entropy_coef),
            normalize_advantage=True,
        )
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr)
        #: The rollout of the last :meth:`step`, with its novelty rewards (for metrics and plots).
        self.last_rollout: TensorDictBase | None = None

    def novelty_reward(self, rollout: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-step novelty rewards ``[*B, L, 1]`` of a rollout ``[*B, L]`` and its windows' novelty ``[K]``."""
        length, window = rollout.batch_size[-1], self.dataset.window
        flat = rollout.reshape(-1, length)
        done = flat.get((NEXT, DONE)).reshape(flat.batch_size)
        rows, starts = window_starts(done, window, self.dataset.stride)
        time_index = starts[:, None] + torch.arange(window + 1)
        positions = flat.get(self.position_key)[rows[:, None], time_index]  # [K, T + 1, P]
        reward = torch.zeros(flat.batch_size)
        reference = self.dataset.positions(self.position_key) if len(self.dataset) else positions[:0]
        if self.within_batch:
            reference = torch.cat([reference, positions])
        num_neighbours = reference.shape[0] - int(self.within_batch)  # a window is not its own neighbour
        if rows.numel() == 0 or num_neighbours < 1:
            return reward.reshape(*rollout.batch_size, 1), torch.zeros(rows.numel())
        distances = trajectory_distance(positions, reference, pairwise=True)  # [K, M (+ K)]
        if self.within_batch:
            distances[:, reference.shape[0] - rows.numel() :].fill_diagonal_(float("inf"))
        distances, index = distances.topk(min(self.k, num_neighbours), largest=False)
        per_step = (positions[:, None] - reference[index]).norm(dim=-1).mean(1)  # [K, T + 1]
        # the action at window step j leads to state j + 1
        reward.index_put_(
            (rows[:, None].expand(-1, window), time_index[:, :-1]), per_step[:, 1:], accumulate=True
        )
        return reward.reshape(*rollout.batch_size, 1), distances.mean(1)

    def step(self) -> dict[str, float]:
        """One rollout, its novelty rewards, a dataset update and PPO (not on a first, rewardless step)."""
        rewarded = len(self.dataset) > 0 or self.within_batch
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            rollout = self.env.rollout(self.rollout_steps, self.actor, break_when_any_done=False)
        for key in (OBSERVATION, self.position_key):
            if not rollout.get(key).isfinite().all():
                raise ValueError(
                    f"data policy: the environment gave NaN or inf in {key!r}; the dataset and everything "
                    "learnt from it would be NaN"
                )
        reward, novelty = self.novelty_reward(rollout)
        rollout.set((NEXT, REWARD), reward)
        added = self.dataset.extend(rollout)
        self.last_rollout = rollout
        stats: dict[str, float] = {
            "frames": rollout.numel(),
            "windows_added": added,
            "dataset_size": len(self.dataset),
            "novelty": novelty.mean().item() if novelty.numel() else 0.0,
            "reward_per_step": reward.mean().item(),
        }
        if rewarded:
            stats.update(self._update(rollout))
        return stats

    def _update(self, rollout: TensorDictBase) -> dict[str, float]:
        with torch.no_grad():
            self.advantage(rollout)
        flat = rollout.reshape(-1)
        totals = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
        updates = 0
        for _ in range(self.epochs):
            for index in torch.randperm(flat.numel()).split(self.minibatch_size):
                out = self.loss(flat[index])
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                self.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.loss.parameters(), 1.0)
                self.optimizer.step()
                for key in totals:
                    totals[key] += out[key].mean().item()
                updates += 1
        stats = {key: value / updates for key, value in totals.items()}
        if not all(math.isfinite(v) for v in stats.values()):
            raise ValueError(
                f"data policy: its PPO loss became NaN or inf ({stats}); nothing after it can be trusted"
            )
        return stats
