"""NoveltySearchPolicy: the per-step novelty reward, filling the dataset, learning, bad input, coverage."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse import _keys
from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset, trajectory_novelty
from torchrl_htse.envs import PointEnv


def test_novelty_reward_is_handed_out_per_step():
    dataset = TrajectoryDataset(window=3, capacity=10, keys=[_keys.POSITION])
    reference = TensorDict(
        {_keys.POSITION: torch.zeros(1, 4, 2), ("next", "done"): torch.zeros(1, 4, 1, dtype=torch.bool)},
        [1, 4],
    )
    dataset.extend(reference)  # one window staying at the origin
    policy = NoveltySearchPolicy(PointEnv(1, seed=0), dataset, rollout_steps=10, k=3, within_batch=False)
    x = torch.arange(9.0)  # one row moving along x: 9 steps -> windows starting at 0 and 3 (6 needs step 9)
    rollout = TensorDict(
        {
            _keys.POSITION: torch.stack([x, torch.zeros(9)], -1)[None],
            ("next", "done"): torch.zeros(1, 9, 1, dtype=torch.bool),
        },
        [1, 9],
    )
    reward, novelty = policy.novelty_reward(rollout)
    assert reward.shape == (1, 9, 1)
    # the action at step t leads to x = t + 1, at distance t + 1 from the origin; steps 6-8 are in no window
    torch.testing.assert_close(reward[0, :, 0], torch.tensor([1.0, 2, 3, 4, 5, 6, 0, 0, 0]))
    torch.testing.assert_close(
        novelty,
        trajectory_novelty(
            rollout[_keys.POSITION][0, :7].unfold(0, 4, 3).transpose(1, 2), dataset.positions()
        ),
    )


def test_novelty_reward_within_batch_counts_the_other_new_windows():
    dataset = TrajectoryDataset(window=3, capacity=10, keys=[_keys.POSITION])  # empty
    policy = NoveltySearchPolicy(PointEnv(1, seed=0), dataset, rollout_steps=10, k=5, within_batch=True)
    positions = torch.zeros(2, 4, 2)
    positions[0, :, 0] = torch.arange(4.0)  # row 0 moves along x, row 1 stays at the origin
    rollout = TensorDict(
        {_keys.POSITION: positions, ("next", "done"): torch.zeros(2, 4, 1, dtype=torch.bool)}, [2, 4]
    )
    reward, novelty = policy.novelty_reward(rollout)
    # each window's only neighbour is the other one (never itself), k capped at 1
    torch.testing.assert_close(reward[..., 0], torch.tensor([[1.0, 2, 3, 0], [1, 2, 3, 0]]))
    torch.testing.assert_close(novelty, torch.tensor([6.0, 6.0]))


@pytest.mark.parametrize("within_batch", [False, True])
def test_novelty_policy_fills_the_dataset_and_learns(within_batch):
    env = PointEnv(4, seed=0)
    dataset = TrajectoryDataset(window=20, capacity=1000)
    policy = NoveltySearchPolicy(
        env, dataset, rollout_steps=60, minibatch_size=64, epochs=1, within_batch=within_batch
    )
    first = policy.step()  # without within_batch, the empty dataset gives no reward: the step only fills it
    assert first["frames"] == 240 and first["windows_added"] == 4 * 2
    assert ("loss_objective" in first) == within_batch
    before = [p.detach().clone() for p in policy.actor.parameters()]
    second = policy.step()
    assert second["dataset_size"] == 16 and second["novelty"] > 0 and "loss_objective" in second
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.actor.parameters()))
    assert policy.last_rollout["next", "reward"].shape == (4, 60, 1)


def test_novelty_policy_bad_input():
    env = PointEnv(2, seed=0)
    with pytest.raises(ValueError, match="position_key"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5, keys=[_keys.OBSERVATION]))
    with pytest.raises(ValueError, match="env does not write"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5, keys=["xy"]), position_key="xy")
    with pytest.raises(TypeError, match="dataset"):
        NoveltySearchPolicy(env, object())
    with pytest.raises(ValueError, match="rollout_steps"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5), rollout_steps=0)


@pytest.mark.slow
def test_novelty_policy_covers_more_than_random_and_passes_the_wall_both_ways():
    """POINT, 32 copies x 100 rollouts of 200 steps (640k frames, about 75 s on one thread)."""
    from torchrl_htse.envs import POINT_LAYOUT, point_route_class
    from torchrl_htse.metrics import grid_cells

    def coverage(positions):
        return grid_cells(positions.reshape(-1, 2), POINT_LAYOUT.arena, (20, 20)).unique().numel() / 400

    dataset = TrajectoryDataset(window=50, capacity=100_000)
    policy = NoveltySearchPolicy(
        PointEnv(32, seed=0), dataset, rollout_steps=200, lr=1e-3, entropy_coef=1e-2, minibatch_size=512
    )
    episodes = []
    for _ in range(100):
        policy.step()
        episodes.append(policy.last_rollout[_keys.POSITION])
    episodes = torch.cat(episodes)
    random_env = PointEnv(32, seed=0)
    random = torch.cat(
        [random_env.rollout(200, break_when_any_done=False)[_keys.POSITION] for _ in range(100)]
    )
    assert coverage(episodes) > coverage(random) + 0.15
    assert coverage(dataset.positions()) > coverage(random) + 0.15
    routes = torch.bincount(point_route_class(episodes), minlength=3)
    assert routes[1] > 0 and routes[2] > 0  # above and below the wall
