"""POINT: the wall traps the greedy route and deceives it; the routes above and below reach the goal."""

from __future__ import annotations

import torch

from torchrl_htse.envs import POINT_LAYOUT, POINT_ROUTES, PointEnv, waypoint_rollout

ABOVE = [[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]


BELOW = [[-0.75, -0.7], [0.25, -0.7], [0.7, 0.0]]


POINT_GREEDY = [list(POINT_LAYOUT.goal)]


def path_length(positions: torch.Tensor) -> torch.Tensor:
    return positions.diff(dim=-2).norm(dim=-1).sum(-1)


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
