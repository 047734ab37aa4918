"""Tests of the POINT and MAZE environments (torchrl_htse.envs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from tensordict import TensorDict
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_htse.envs import (
    MAZE_LAYOUT,
    MAZE_ROUTES,
    POINT_LAYOUT,
    POINT_ROUTES,
    MazeEnv,
    PointEnv,
    maze_gaps,
    waypoint_rollout,
)

ABOVE = [[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]
BELOW = [[-0.75, -0.7], [0.25, -0.7], [0.7, 0.0]]
POINT_GREEDY = [list(POINT_LAYOUT.goal)]
MAZE_GREEDY = [list(MAZE_LAYOUT.goal)]


def maze_route(gap1: float, gap2: float, gap3: float) -> list[list[float]]:
    """Waypoints through the given gap x-positions of the three MAZE walls."""
    return [
        [gap1, 0.8],
        [gap1, 1.2],
        [gap2, 1.8],
        [gap2, 2.2],
        [gap3, 2.8],
        [gap3, 3.2],
        list(MAZE_LAYOUT.goal),
    ]


def path_length(positions: torch.Tensor) -> torch.Tensor:
    return positions.diff(dim=-2).norm(dim=-1).sum(-1)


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


def test_point_straight_at_goal_is_trapped():
    env = PointEnv(8, seed=0)
    td = waypoint_rollout(env, torch.tensor(POINT_GREEDY))
    pos = td["next", "position"]
    assert not td["next", "terminated"].any()
    assert pos.shape[-2] == POINT_LAYOUT.max_steps
    # stuck against the middle of the wall, in front of it
    final = pos[:, -1]
    assert (final[:, 0] < 0.0).all() and (final[:, 1].abs() < 0.5).all()
    assert (env.route_class(pos) == POINT_ROUTES.index("did not pass")).all()


def test_point_wall_is_deceptive():
    """From the trapped spot, every step along the wall towards either end first lowers the reward."""
    env = PointEnv(1, seed=0)
    goal = torch.tensor(POINT_LAYOUT.goal)
    along_wall = torch.stack([torch.full((11,), -0.06), torch.linspace(0.0, 0.6, 11)], -1)
    reward = -(along_wall - goal).pow(2).sum(-1)
    assert (reward.diff() < 0).all()
    assert (env.route_class(along_wall[None]) == POINT_ROUTES.index("did not pass")).all()


def test_point_routes_above_and_below_reach_goal_with_equal_length():
    lengths = {}
    for name, route in [("above", ABOVE), ("below", BELOW)]:
        env = PointEnv(8, seed=0)
        td = waypoint_rollout(env, torch.tensor(route))
        assert td["next", "terminated"].any(-2).all(), f"route {name} must reach the goal"
        pos = td["next", "position"]
        assert (env.route_class(pos) == POINT_ROUTES.index(name)).all()
        # the return of going round beats staying trapped
        lengths[name] = path_length(pos).mean()
    assert abs(lengths["above"] - lengths["below"]) / lengths["above"] < 0.05


def test_point_going_round_beats_greedy_return():
    env = PointEnv(8, seed=0)
    greedy = waypoint_rollout(env, torch.tensor(POINT_GREEDY))["next", "reward"].sum((-2, -1))
    env = PointEnv(8, seed=0)
    td = waypoint_rollout(env, torch.tensor(ABOVE))
    alive = (
        ~td["next", "done"].cumsum(-2).bool() | td["next", "done"]
    )  # steps up to and including the first done
    round_trip = (td["next", "reward"] * alive).sum((-2, -1))
    assert (round_trip > greedy).all()


def test_maze_greed_stalls_at_second_wall():
    env = MazeEnv(4, seed=0)
    td = waypoint_rollout(env, torch.tensor(MAZE_GREEDY))
    assert not td["next", "terminated"].any()
    gaps = maze_gaps(td["next", "position"])
    assert (gaps[:, 0] >= 0).all() and (gaps[:, 1] == -1).all()
    final_y = td["next", "position"][:, -1, 1]
    assert ((final_y > 1.0) & (final_y < 2.0)).all()


@pytest.mark.parametrize(
    ("route", "expected_gaps"),
    [
        (maze_route(0.0, 1.5, 0.6), [1, 1, 1]),
        (maze_route(-1.2, -1.5, -0.6), [0, 0, 0]),
        (maze_route(1.2, 1.5, -0.6), [2, 1, 0]),
    ],
)
def test_maze_routes_reach_goal_and_are_classified(route, expected_gaps):
    env = MazeEnv(3, seed=1)
    td = waypoint_rollout(env, torch.tensor(route))
    assert td["next", "terminated"].any(-2).all()
    pos = td["next", "position"]
    assert maze_gaps(pos).tolist() == [expected_gaps] * 3
    names = {MAZE_ROUTES[c] for c in env.route_class(pos).tolist()}
    assert len(names) == 1 and "not passed" not in next(iter(names))


def test_route_classes_differ_between_routes():
    env = MazeEnv(2, seed=0)
    routes = torch.stack([torch.tensor(maze_route(0.0, 1.5, 0.6)), torch.tensor(maze_route(0.0, -1.5, 0.6))])
    td = waypoint_rollout(env, routes)
    classes = env.route_class(td["next", "position"])
    assert classes[0] != classes[1]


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


def test_gymnasium_ids_pass_gymnasiums_checker():
    for env_id in ["torchrl_htse/Point-v0", "torchrl_htse/Maze-v0"]:
        env = gym.make(env_id)
        gym_check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert obs.shape == (6,) and info["position"].shape == (2,)


def test_gymnasium_env_has_the_same_dynamics_as_the_batched_env():
    """One source of truth: same seed and actions give the same trajectory in both."""
    gym_env = gym.make("torchrl_htse/Point-v0")
    obs, _ = gym_env.reset(seed=11)
    env = PointEnv(1, seed=11)
    td = env.reset()
    np.testing.assert_allclose(obs, td["observation"][0].numpy(), atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, size=2).astype(np.float32)
        obs, reward, *_ = gym_env.step(a)
        td["action"] = torch.from_numpy(a)[None]
        td = env.step(td)
        np.testing.assert_allclose(obs, td["next", "observation"][0].numpy(), atol=1e-6)
        np.testing.assert_allclose(reward, td["next", "reward"].item(), rtol=1e-5)
        td = td["next"]


def test_gymnasium_id_in_torchrl_gymenv():
    env = GymEnv("torchrl_htse/Point-v0")
    check_env_specs(env)
    serial = SerialEnv(2, lambda: GymEnv("torchrl_htse/Maze-v0"))
    td = serial.rollout(5)
    assert td["next", "observation"].shape == (2, 5, 6)
    serial.close()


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
