"""The trajectory dataset the embedding model learns from, kept in a TorchRL replay buffer."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, ReplayBuffer

from torchrl_htse._keys import ACTION, DONE, NEXT, OBSERVATION, POSITION
from torchrl_htse._validation import check_positive_int
from torchrl_htse.data._windows import trajectory_windows

__all__ = ["TrajectoryDataset"]

_CHECKPOINT = "checkpoint"
_STORAGE = "storage"


class TrajectoryDataset:
    """Windows ``s_0..s_T`` of collected episodes in a TorchRL :class:`~torchrl.data.ReplayBuffer`.

    :meth:`extend` cuts rollouts into windows of ``window + 1`` steps that lie inside one episode
    (:func:`trajectory_windows`) and stores the observation, position and action entries; :meth:`sample`
    returns a ``[batch_size, window + 1]`` trajectory batch, as
    :class:`~torchrl_htse.objectives.TrajectoryEmbeddingLoss` reads it. When full, the oldest windows are
    overwritten first.

    Without ``path`` the windows live in memory (``LazyTensorStorage``). With ``path`` they live in
    memory-mapped files under it (``LazyMemmapStorage``); :meth:`save` writes the buffer's state there and a
    dataset created later with the same ``path`` starts from what was saved, so it survives a restart.

    Args:
        window: ``T``, steps per window (paper: 50 for POINT and MAZE, 30 for HIWAY).
        capacity: the most windows kept.

    Keyword Args:
        path: directory for the memory-mapped storage and the saved state.
        stride: steps between window starts in an episode (default: ``window``).
        keys: entries stored per step.
        done_key: end-of-episode flag of the rollouts.
        batch_size: default size of :meth:`sample`.

    Examples:
        >>> import torch
        >>> from torchrl_htse.data import TrajectoryDataset
        >>> from torchrl_htse.envs import PointEnv
        >>> env = PointEnv(4, seed=0)
        >>> dataset = TrajectoryDataset(window=50, capacity=1000, batch_size=8)
        >>> dataset.extend(env.rollout(200, break_when_any_done=False))  # 200-step episodes: 3 windows each
        12
        >>> len(dataset), dataset.sample().batch_size
        (12, torch.Size([8, 51]))
    """

    def __init__(
        self,
        window: int = 50,
        capacity: int = 100_000,
        *,
        path: str | Path | None = None,
        stride: int | None = None,
        keys: Sequence[NestedKey] = (OBSERVATION, POSITION, ACTION),
        done_key: NestedKey = (NEXT, DONE),
        batch_size: int = 128,
    ) -> None:
        self.window = check_positive_int("window", window)
        self.capacity = check_positive_int("capacity", capacity)
        self.stride = window if stride is None else check_positive_int("stride", stride)
        self.batch_size = check_positive_int("batch_size", batch_size)
        if not keys:
            raise ValueError("keys must name at least one entry")
        self.keys = list(keys)
        self.done_key = done_key
        self.path = None if path is None else Path(path)
        if self.path is None:
            storage = LazyTensorStorage(capacity)
        else:
            storage = LazyMemmapStorage(capacity, scratch_dir=self.path / _STORAGE, existsok=True)
        self.buffer = ReplayBuffer(storage=storage)
        if self.path is not None and (self.path / _CHECKPOINT).exists():
            self.buffer.loads(self.path / _CHECKPOINT)

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, rollout: TensorDictBase) -> int:
        """Adds the windows of a rollout ``[*B, L]`` (time last); returns how many were added."""
        missing = [key for key in self.keys if key not in rollout.keys(True)]
        if missing:
            raise ValueError(f"rollout lacks the entries {missing} (keys={self.keys})")
        windows = trajectory_windows(
            rollout, self.window, stride=self.stride, keys=self.keys, done_key=self.done_key
        )
        if windows.shape[0]:
            self.buffer.extend(windows.contiguous())
        return windows.shape[0]

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """A random batch of windows, ``[batch_size, window + 1]`` (sampled with replacement)."""
        if len(self) == 0:
            raise ValueError("the dataset is empty: extend it before sampling")
        batch_size = self.batch_size if batch_size is None else check_positive_int("batch_size", batch_size)
        return self.buffer.sample(batch_size)

    def windows(self) -> TensorDictBase:
        """Every stored window, ``[len(self), window + 1]`` (in storage order)."""
        return self.buffer[: len(self)]

    def positions(self, position_key: NestedKey = POSITION) -> torch.Tensor:
        """Every stored window's positions, ``[len(self), window + 1, P]``."""
        if position_key not in self.keys:
            raise ValueError(f"position_key={position_key!r} is not stored (keys={self.keys})")
        if len(self) == 0:
            return torch.zeros(0, self.window + 1, 0)
        return self.windows().get(position_key)

    def save(self) -> None:
        """Writes the buffer's state under ``path`` so that a new dataset with that path resumes from it."""
        if self.path is None:
            raise ValueError("save needs the dataset to have been created with a path")
        self.buffer.dumps(self.path / _CHECKPOINT)
