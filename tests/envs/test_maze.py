"""MAZE: greed stalls at the second wall; routes through the gaps reach the goal and are classified."""

from __future__ import annotations

import pytest
import torch

from torchrl_htse.envs import MAZE_LAYOUT, MAZE_ROUTES, MazeEnv, maze_gaps, waypoint_rollout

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
