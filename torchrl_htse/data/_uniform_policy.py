"""A data policy that acts uniformly at random: the ablation of HTSE's novelty-seeking one."""

from __future__ import annotations

from torchrl.envs import EnvBase
from torchrl.envs.utils import RandomPolicy

from torchrl_htse._keys import OBSERVATION
from torchrl_htse._validation import check_positive_int
from torchrl_htse.data._dataset import TrajectoryDataset

__all__ = ["UniformDataPolicy"]


class UniformDataPolicy:
    """Fills a trajectory dataset with rollouts of uniformly random actions (TorchRL's
    :class:`~torchrl.envs.utils.RandomPolicy` over the env's action spec), and learns nothing.

    It takes the place of :class:`~torchrl_htse.data.NoveltySearchPolicy` (same :meth:`step` and statistics)
    where an ablation asks what the novelty search brings over data that merely covers the start region.

    Args:
        env: a batched TorchRL environment.
        dataset: the trajectory dataset to fill.

    Keyword Args:
        rollout_steps: steps per environment per :meth:`step` (e.g. the episode length).

    Examples:
        >>> from torchrl_htse.data import TrajectoryDataset, UniformDataPolicy
        >>> from torchrl_htse.envs import PointEnv
        >>> dataset = TrajectoryDataset(window=10, capacity=100)
        >>> policy = UniformDataPolicy(PointEnv(4, seed=0), dataset, rollout_steps=30)
        >>> stats = policy.step()
        >>> stats["frames"], stats["dataset_size"] > 0
        (120, True)
    """

    def __init__(self, env: EnvBase, dataset: TrajectoryDataset, *, rollout_steps: int) -> None:
        self.env = env
        self.dataset = dataset
        self.rollout_steps = check_positive_int("rollout_steps", rollout_steps)
        self.actor = RandomPolicy(env.full_action_spec)
        self.last_rollout = None

    def step(self) -> dict[str, float]:
        """One rollout of random actions, added to the dataset."""
        rollout = self.env.rollout(self.rollout_steps, self.actor, break_when_any_done=False)
        if not rollout.get(OBSERVATION).isfinite().all():
            raise ValueError(
                f"data policy: the environment gave NaN or inf in {OBSERVATION!r}; the dataset and everything "
                "learnt from it would be NaN"
            )
        added = self.dataset.extend(rollout)
        self.last_rollout = rollout
        return {"frames": rollout.numel(), "windows_added": added, "dataset_size": len(self.dataset)}
