"""NavigationEnv on POINT and MAZE: specs, reward, resets, truncation, seeding, walls, clipping, bad input,
simulation state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_htse.envs import MAZE_LAYOUT, POINT_LAYOUT, MazeEnv, PointEnv, waypoint_rollout

ABOVE = [[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]


@pytest.mark.parametrize("env_cls", [PointEnv, MazeEnv])
@pytest.mark.parametrize("num_envs", [1, 5, (2, 3)])
def test_specs(env_cls, num_envs):
    env = env_cls(num_envs, seed=0)
    check_env_specs(env)
    shape = (num_envs,) if isinstance(num_envs, int) else num_envs
    assert env.batch_size == torch.Size(shape)
    td = env.rollout(7)
    assert td["observation"].shape == (*shape, 7, 6)
    assert td["next", "position"].shape == (*shape, 7, 2)
    assert td["next", "reward"].shape == (*shape, 7, 1)
    # position is the xy of the observation; z and vz stay 0 for a planar point mass
    torch.testing.assert_close(td["next", "position"], td["next", "observation"][..., :2])
    assert (td["next", "observation"][..., [2, 5]] == 0).all()


def test_reward_is_minus_squared_distance_by_default():
    env = PointEnv(4, seed=0)
    td = env.rollout(3)
    goal = torch.tensor(POINT_LAYOUT.goal)
    expected = -(td["next", "position"] - goal).square().sum(-1, keepdim=True)
    torch.testing.assert_close(td["next", "reward"], expected)
    env = PointEnv(4, seed=0, reward="distance")
    td = env.rollout(3)
    expected = -(td["next", "position"] - goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td["next", "reward"], expected)


def test_starts_in_start_region_at_rest():
    env = PointEnv(256, seed=3)
    td = env.reset()
    pos = td["position"]
    assert (pos >= torch.tensor(POINT_LAYOUT.start_low)).all() and (
        pos <= torch.tensor(POINT_LAYOUT.start_high)
    ).all()
    assert pos.std(0).min() > 0.01, "start positions should be random"
    assert (td["observation"][:, 3:] == 0).all()


def test_partial_reset_only_touches_masked_copies():
    env = PointEnv(6, seed=0)
    td = env.reset()
    td["action"] = torch.ones(6, 2)
    for _ in range(10):
        td = env.step(td)["next"].clone()
        td["action"] = torch.ones(6, 2)
    before = td["position"].clone()
    mask = torch.tensor([True, False, True, False, False, False]).unsqueeze(-1)
    out = env.reset(td.clone().set("_reset", mask))
    after = out["position"]
    torch.testing.assert_close(after[~mask.squeeze(-1)], before[~mask.squeeze(-1)])
    assert (after[mask.squeeze(-1), 0] < -0.69).all(), "reset copies go back to the start region"
    np.testing.assert_array_equal(env.simulator.steps, [0, 10, 0, 10, 10, 10])


def test_truncates_after_max_steps():
    env = PointEnv(3, seed=0)
    td = env.rollout(POINT_LAYOUT.max_steps + 5, break_when_any_done=False)
    truncated = td["next", "truncated"].squeeze(-1)
    assert truncated[:, POINT_LAYOUT.max_steps - 1].all()
    assert not truncated[:, : POINT_LAYOUT.max_steps - 1].any()


@pytest.mark.parametrize("env_cls", [PointEnv, MazeEnv])
def test_seeding_is_reproducible(env_cls):
    actions = torch.rand(40, 4, 2) * 2 - 1

    def run(seed):
        env = env_cls(4)
        env.set_seed(seed)
        td = env.reset()
        positions = [td["position"]]
        for a in actions:
            td["action"] = a
            td = env.step(td)["next"]
            positions.append(td["position"])
        return torch.stack(positions)

    torch.testing.assert_close(run(7), run(7))
    assert not torch.allclose(run(7), run(8))
    torch.testing.assert_close(env_cls(4, seed=5).reset()["position"], env_cls(4, seed=5).reset()["position"])


def test_walls_are_never_crossed():
    env = MazeEnv(64, seed=0)
    td = env.rollout(400, break_when_any_done=False)  # random actions
    pos = td["next", "position"].reshape(-1, 2).numpy()
    for box in MAZE_LAYOUT.walls:
        assert not box.contains(pos).any(), f"a random walk went inside {box}"
    x0, x1, y0, y1 = MAZE_LAYOUT.arena
    assert (
        (pos[:, 0] > x0).all()
        and (pos[:, 0] < x1).all()
        and (pos[:, 1] > y0).all()
        and (pos[:, 1] < y1).all()
    )


def test_action_is_clipped_to_unit_box():
    env_a, env_b = PointEnv(2, seed=0), PointEnv(2, seed=0)
    ta, tb = env_a.reset(), env_b.reset()
    ta["action"] = torch.full((2, 2), 5.0)
    tb["action"] = torch.ones(2, 2)
    torch.testing.assert_close(env_a.step(ta)["next", "position"], env_b.step(tb)["next", "position"])


def test_goal_termination_can_be_switched_off():
    env = PointEnv(2, seed=0, terminate_on_goal=False)
    td = waypoint_rollout(env, torch.tensor(ABOVE))
    assert not td["next", "terminated"].any()
    assert td["next", "truncated"][:, -1].all()


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": (2, -1)}, "num_envs"),
        ({"num_envs": 2.5}, "num_envs must be a positive int or a tuple of positive ints, got 2.5"),
        ({"num_envs": "4"}, "num_envs must be a positive int or a tuple of positive ints, got '4'"),
        ({"num_envs": 2, "reward": "manhattan"}, "reward"),
        ({"num_envs": 2, "frame_skip": 0}, "frame_skip"),
        ({"num_envs": 2, "max_speed": -1.0}, "max_speed"),
        ({"num_envs": 2, "nthread": 0}, "nthread"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, argument):
    with pytest.raises(ValueError, match=argument):
        PointEnv(**kwargs)


def test_malformed_action_is_refused():
    env = PointEnv(3, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(3, 3)
    with pytest.raises((ValueError, RuntimeError), match="action"):
        env.step(td)


def test_simulation_state_continues_mid_episode_and_refuses_another_batch():
    env = PointEnv(4, seed=0)
    td = env.reset()
    for _ in range(7):  # mid-episode, some copies moving
        td = env.rand_step(td)["next"].exclude("reward", "done", "terminated", "truncated")
    saved = env.simulation_state()
    actions = torch.rand(5, 4, 2) * 2 - 1

    def play():
        out = []
        for a in actions:
            out.append(env.step(TensorDict({"action": a}, batch_size=[4]))["next", "position"])
        return torch.stack(out)

    first = play()
    env.load_simulation_state(saved)
    torch.testing.assert_close(play(), first, rtol=0, atol=0)
    with pytest.raises(ValueError, match="copies"):
        PointEnv(3, seed=0).load_simulation_state(saved)


def test_point_env_refuses_what_would_go_silently_wrong():
    env = PointEnv(2, seed=0)
    td = env.fake_tensordict().set("action", torch.zeros(2, 2))
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(td)  # it would start from MuJoCo's default state
    td = env.reset().set("action", torch.zeros(2, 2))
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(td)
    with pytest.raises(ValueError, match="device must be 'cpu'"):
        PointEnv(2, device="cuda")
    with pytest.raises(ValueError, match="seed must be None or an int >= 0"):
        PointEnv(2, seed=-1)
