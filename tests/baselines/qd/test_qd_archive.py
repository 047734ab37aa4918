"""QD-PPO's outcome archive: k-NN novelty, the archive, episode outcomes and the novelty reward."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.baselines.qd import OutcomeArchive, episode_outcomes, knn_novelty, outcome_novelty_reward


def test_knn_novelty_on_hand_made_points():
    reference = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0], [10.0, 10.0]])
    query = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    # (0,0): distances 0, 3, 4, 14.14 -> k=2: 1.5;  (3,4): 5, 4, 3, 9.22 -> k=2: 3.5, k=3: 4
    torch.testing.assert_close(knn_novelty(query, reference, k=2), torch.tensor([1.5, 3.5]))
    torch.testing.assert_close(knn_novelty(query, reference, k=3), torch.tensor([7.0 / 3, 4.0]))
    # more neighbours asked than stored: all are used
    all_four = (0 + 3 + 4 + math.hypot(10, 10)) / 4
    torch.testing.assert_close(knn_novelty(query[:1], reference, k=10), torch.tensor([all_four]))
    # points that are in the reference: their own copy is left out
    torch.testing.assert_close(
        knn_novelty(reference[:3], reference, k=1, exclude_self=True), torch.tensor([3.0, 3.0, 4.0])
    )
    assert knn_novelty(query, reference[:0], k=3).tolist() == [0.0, 0.0]  # nothing to compare against
    assert knn_novelty(reference[:1], reference[:1], k=3, exclude_self=True).tolist() == [0.0]


def test_archive_keeps_the_newest_outcomes_and_round_trips():
    archive = OutcomeArchive(2, k=1, capacity=3)
    archive.add(torch.tensor([[0.0, 0.0], [1.0, 0.0]]))
    archive.add(torch.tensor([[2.0, 0.0], [3.0, 0.0]]))
    assert len(archive) == 3 and archive.outcomes[:, 0].tolist() == [1.0, 2.0, 3.0]  # oldest dropped
    torch.testing.assert_close(archive.novelty(torch.tensor([[0.0, 0.0]])), torch.tensor([1.0]))
    other = OutcomeArchive(2, k=1)
    other.load_state_dict(archive.state_dict())
    torch.testing.assert_close(other.outcomes, archive.outcomes)
    with pytest.raises(ValueError, match="outcomes"):
        archive.add(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="outcomes"):
        archive.add(torch.tensor([[float("nan"), 0.0]]))
    with pytest.raises(ValueError, match="k"):
        OutcomeArchive(2, k=0)


def hand_batch() -> TensorDict:
    """2 agents, 1 env, 4 steps: agent 0 ends episodes at t=1 (at (1, 0)) and t=3 (at (0, 0)); agent 1 at t=3 (at (0, 6))."""
    done = torch.zeros(2, 1, 4, 1, dtype=torch.bool)
    done[0, 0, 1] = done[0, 0, 3] = done[1, 0, 3] = True
    position = torch.full((2, 1, 4, 2), 7.0)
    position[0, 0, 1] = torch.tensor([1.0, 0.0])
    position[0, 0, 3] = torch.tensor([0.0, 0.0])
    position[1, 0, 3] = torch.tensor([0.0, 6.0])
    reward = torch.ones(2, 1, 4, 1)
    return TensorDict({"next": {"done": done, "position": position, "reward": reward}}, batch_size=[2, 1, 4])


def test_episode_outcomes_are_the_final_positions():
    outcomes, mask = episode_outcomes(hand_batch())
    assert outcomes.tolist() == [[1.0, 0.0], [0.0, 0.0], [0.0, 6.0]]
    assert mask.shape == (2, 1, 4) and mask.sum() == 3


def test_novelty_reward_is_given_at_the_done_steps_only():
    data = hand_batch()
    archive = OutcomeArchive(2, k=1)
    reward = outcome_novelty_reward(data, archive)
    assert reward.shape == data["next", "reward"].shape
    # nearest other outcome: (1,0) <-> (0,0) at 1; (0,6) -> (0,0) at 6
    expected = torch.zeros(2, 1, 4)
    expected[0, 0, 1], expected[0, 0, 3], expected[1, 0, 3] = 1.0, 1.0, 6.0
    torch.testing.assert_close(reward.squeeze(-1), expected)
    assert len(archive) == 3
    # scored against the archive as it is: each outcome now finds its own earlier copy
    again = outcome_novelty_reward(data, archive, update_archive=False)
    assert again.abs().sum() == 0 and len(archive) == 3


def test_novelty_reward_refuses_an_archive_smaller_than_the_batch():
    with pytest.raises(ValueError, match="capacity"):
        outcome_novelty_reward(hand_batch(), OutcomeArchive(2, capacity=2))
