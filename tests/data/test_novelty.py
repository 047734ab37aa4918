"""trajectory_novelty: the mean distance to the k nearest stored trajectories."""

from __future__ import annotations

import pytest
import torch

from torchrl_htse.data import trajectory_novelty
from torchrl_htse.objectives import trajectory_distance


def test_novelty_hand_computed():
    reference = torch.stack([torch.zeros(3, 2), torch.tensor([[3.0, 0.0]] * 3)])  # two constant trajectories
    new = torch.tensor([[[0.0, 4.0]] * 3])  # 3 steps at (0, 4): distance 4 and 5 per step
    assert trajectory_novelty(new, reference, k=1).item() == pytest.approx(12.0)
    assert trajectory_novelty(new, reference, k=2).item() == pytest.approx((12.0 + 15.0) / 2)
    assert trajectory_novelty(new, reference, k=10).item() == pytest.approx(13.5)  # k > M: all references


def test_novelty_chunked_matches_and_stored_trajectories_are_not_novel():
    reference, new = torch.randn(50, 11, 2), torch.randn(7, 11, 2)
    full = trajectory_novelty(new, reference, k=5, chunk_size=4096)
    torch.testing.assert_close(trajectory_novelty(new, reference, k=5, chunk_size=3), full)
    expected = trajectory_distance(new, reference, pairwise=True).topk(5, largest=False).values.mean(1)
    torch.testing.assert_close(full, expected)
    assert (trajectory_novelty(reference[:4], reference, k=1) == 0).all()


def test_novelty_bad_input():
    with pytest.raises(ValueError, match="reference"):
        trajectory_novelty(torch.zeros(2, 3, 2), torch.zeros(0, 3, 2))
    with pytest.raises(ValueError, match="positions"):
        trajectory_novelty(torch.zeros(3, 2), torch.zeros(4, 3, 2))
    with pytest.raises(ValueError, match="T=4"):
        trajectory_novelty(torch.zeros(2, 4, 2), torch.zeros(4, 3, 2))
    with pytest.raises(ValueError, match="k"):
        trajectory_novelty(torch.zeros(2, 3, 2), torch.zeros(4, 3, 2), k=0)
