"""TrajectoryDataset: extend and sample, capacity, the embedding loss's batches, a restart, bad input."""

from __future__ import annotations

import pytest
import torch
from helpers import episodes_rollout

from torchrl_htse import _keys
from torchrl_htse.data import TrajectoryDataset
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss


def test_dataset_extend_sample_and_positions(point_rollout):
    random, scripted = point_rollout
    dataset = TrajectoryDataset(window=50, capacity=100, batch_size=5)
    assert dataset.extend(random) == 12
    assert len(dataset) == 12
    batch = dataset.sample()
    assert batch.batch_size == (5, 51)
    assert set(batch.keys()) == {_keys.OBSERVATION, _keys.POSITION, _keys.ACTION}
    assert dataset.sample(7).batch_size == (7, 51)
    assert dataset.positions().shape == (12, 51, 2)
    torch.testing.assert_close(dataset.positions()[1], random[_keys.POSITION][0, 50:101])
    assert dataset.extend(scripted) == 0  # the scripted episodes reach the goal in fewer than 51 steps


def test_dataset_capacity_overwrites_the_oldest():
    dataset = TrajectoryDataset(window=4, capacity=5)
    dataset.extend(episodes_rollout({}, rows=2, length=10))  # 2 windows per row
    dataset.extend(episodes_rollout({}, rows=2, length=10))
    assert len(dataset) == 5
    assert dataset.windows().batch_size == (5, 5)


def test_dataset_batch_feeds_the_embedding_loss(point_rollout):
    random, _ = point_rollout
    dataset = TrajectoryDataset(window=50, capacity=100, batch_size=8)
    dataset.extend(random)
    loss = TrajectoryEmbeddingLoss(TrajectoryVAE.from_dims(6, hidden_size=8), ZConditionedActor(6, 2))
    out = loss(dataset.sample())
    assert all(torch.isfinite(out[key]) for key in out.keys())


def test_dataset_survives_a_restart(tmp_path):
    dataset = TrajectoryDataset(window=4, capacity=50, path=tmp_path / "data")
    dataset.extend(episodes_rollout({0: [9]}, rows=2, length=20))
    dataset.save()
    stored = dataset.windows().clone()
    del dataset
    reopened = TrajectoryDataset(window=4, capacity=50, path=tmp_path / "data")
    assert len(reopened) == len(stored)
    torch.testing.assert_close(reopened.windows()[_keys.OBSERVATION], stored[_keys.OBSERVATION])
    # ... and keeps growing from there
    reopened.extend(episodes_rollout({}, rows=1, length=10))
    assert len(reopened) == len(stored) + 2
    assert TrajectoryDataset(window=4, capacity=50, path=tmp_path / "elsewhere").__len__() == 0


def test_dataset_bad_input():
    dataset = TrajectoryDataset(window=4, capacity=10)
    with pytest.raises(ValueError, match="empty"):
        dataset.sample()
    with pytest.raises(ValueError, match="lacks the entries"):
        dataset.extend(episodes_rollout({}).exclude(_keys.POSITION))
    with pytest.raises(ValueError, match="path"):
        dataset.save()
    with pytest.raises(ValueError, match="capacity"):
        TrajectoryDataset(window=4, capacity=0)
    with pytest.raises(ValueError, match="window"):
        TrajectoryDataset(window=-1)
