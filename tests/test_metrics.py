"""Tests of the quality-diversity metrics (torchrl_htse.metrics) against hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_htse.envs import MAZE_LAYOUT, POINT_LAYOUT, PointEnv, waypoint_rollout
from torchrl_htse.metrics import (
    distinct_routes,
    grid_archive_scores,
    grid_cells,
    median_agent_return,
    population_metrics,
    resample_trajectories,
    signed_log,
    trajectory_distance_stats,
    vendi_score,
    worst_return,
)


def test_signed_log_matches_paper_scale_for_large_returns():
    r = torch.tensor([-1000.0, -50.0, 50.0, 1000.0])
    paper = torch.sign(r) * torch.log(r.abs())
    assert (signed_log(r) - paper).abs().max() < 0.03
    assert signed_log(torch.tensor(0.0)) == 0
    assert (signed_log(torch.linspace(-5, 5, 11)).diff() > 0).all(), "monotone"


def test_median_agent_is_an_agent():
    r = torch.tensor([3.0, 1.0, 2.0, 10.0, -4.0])
    assert median_agent_return(r) == 2.0
    assert median_agent_return(torch.tensor([1.0, 2.0])) == 1.0


def test_distinct_routes_with_mask():
    classes = torch.tensor([0, 1, 1, 2, 2, 2])
    assert distinct_routes(classes) == 3
    assert distinct_routes(classes, torch.tensor([False, True, True, False, False, False])) == 1
    assert distinct_routes(classes, torch.zeros(6, dtype=torch.bool)) == 0


def test_grid_cells_row_major_and_clamped():
    arena = (-1.0, 1.0, -1.0, 1.0)
    pos = torch.tensor([[-1.0, -1.0], [0.99, -0.99], [-0.99, 0.99], [5.0, 5.0], [0.0, 0.0]])
    assert grid_cells(pos, arena, (4, 2)).tolist() == [0, 3, 4, 7, 6]
    with pytest.raises(ValueError, match="arena"):
        grid_cells(pos, (1.0, -1.0, 0.0, 1.0))


def test_archive_keeps_best_per_cell():
    final = torch.tensor([[0.1, 0.1], [0.2, 0.2], [0.6, 0.1], [0.9, 0.9]])
    returns = torch.tensor([-5.0, -1.0, -4.0, -2.0])
    s = grid_archive_scores(final, returns, (0, 1, 0, 1), cells=(2, 2), offset=-10.0)
    # cells: 0 (best -1), 1 (-4), 3 (-2) -> 9 + 6 + 8
    assert s["coverage"] == 0.75
    assert s["qd_score"] == 23.0
    assert s["normalized_qd_score"] == 23.0 / 4


def test_archive_refuses_offset_above_a_return():
    with pytest.raises(ValueError, match="offset"):
        grid_archive_scores(torch.zeros(2, 2), torch.tensor([-5.0, -1.0]), (0, 1, 0, 1), offset=-2.0)
    with pytest.raises(ValueError, match="final_positions"):
        grid_archive_scores(torch.zeros(3, 2), torch.tensor([-5.0, -1.0]), (0, 1, 0, 1), offset=-9.0)


def test_worst_return_bounds_every_random_return():
    env = PointEnv(64, seed=0, terminate_on_goal=False)
    td = env.rollout(200, break_when_any_done=False)
    assert (td["next", "reward"].sum((-2, -1)) > worst_return(POINT_LAYOUT)).all()
    assert worst_return(MAZE_LAYOUT) == -(2.0**2 + 3.6**2) * 400


def test_trajectory_distance_stats_hand_computed():
    t = torch.zeros(3, 5, 2)
    t[1, :, 0] = 3.0  # 3 per step from trajectory 0
    t[2, :, 1] = 4.0  # 4 per step from 0, 5 per step from 1
    s = trajectory_distance_stats(t)
    assert s["min_pairwise_distance"] == pytest.approx(15.0)
    assert s["mean_pairwise_distance"] == pytest.approx((15 + 20 + 25) / 3)
    with pytest.raises(ValueError, match="at least 2"):
        trajectory_distance_stats(t[:1])


def test_resample_respects_lengths():
    x = torch.arange(10.0)
    traj = torch.stack([x, 2 * x], -1).expand(2, 10, 2)
    out = resample_trajectories(traj, 5, lengths=torch.tensor([10, 5]))
    torch.testing.assert_close(out[0, :, 0], torch.tensor([0.0, 2.25, 4.5, 6.75, 9.0]))
    torch.testing.assert_close(out[1, :, 0], torch.tensor([0.0, 1.0, 2.0, 3.0, 4.0]))
    torch.testing.assert_close(out[..., 1], 2 * out[..., 0])
    with pytest.raises(ValueError, match="lengths"):
        resample_trajectories(traj, 5, lengths=torch.tensor([11, 5]))


def test_vendi_score_counts_effective_trajectories():
    base = torch.zeros(6, 20, 2)
    assert vendi_score(base, bandwidth=0.1) == pytest.approx(1.0)
    two_clusters = base.clone()
    two_clusters[3:] += 5.0
    assert vendi_score(two_clusters, bandwidth=0.1) == pytest.approx(2.0, abs=1e-6)
    spread = base + torch.arange(6.0)[:, None, None] * 5
    assert vendi_score(spread, bandwidth=0.1) == pytest.approx(6.0, abs=1e-6)
    # scale free with the default bandwidth
    assert vendi_score(two_clusters * 100) == pytest.approx(vendi_score(two_clusters))


def test_vendi_score_is_invariant_to_order_and_sees_route_diversity():
    env = PointEnv(2, seed=0)
    above = waypoint_rollout(env, torch.tensor([[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]), 120)[
        "next", "position"
    ]
    env = PointEnv(2, seed=0)
    below = waypoint_rollout(env, torch.tensor([[-0.75, -0.7], [0.25, -0.7], [0.7, 0.0]]), 120)[
        "next", "position"
    ]
    t = min(above.shape[1], below.shape[1])
    mixed = torch.cat([above[:, :t], below[:, :t]])
    same = torch.cat([above[:, :t], above[:, :t]])
    assert vendi_score(mixed) > vendi_score(same) + 0.5
    perm = torch.tensor([2, 0, 3, 1])
    assert vendi_score(mixed[perm]) == pytest.approx(vendi_score(mixed))


def test_population_metrics_of_scripted_population():
    routes = {
        "above": [[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]],
        "below": [[-0.75, -0.7], [0.25, -0.7], [0.7, 0.0]],
        "greedy": [[0.7, 0.0]],
    }
    waypoints = torch.nn.utils.rnn.pad_sequence(
        [torch.tensor(routes[k]) for k in ["above", "below", "greedy", "greedy"]],
        batch_first=True,
        padding_value=0,
    )
    # pad shorter routes by repeating their last waypoint
    for i, k in enumerate(["above", "below", "greedy", "greedy"]):
        waypoints[i, len(routes[k]) :] = torch.tensor(routes[k][-1])
    env = PointEnv(4, seed=0)
    td = waypoint_rollout(env, waypoints)
    done = td["next", "done"].squeeze(-1)
    first_done = done.float().argmax(-1)
    alive = torch.arange(done.shape[-1])[None] <= first_done[:, None]
    returns = (td["next", "reward"].squeeze(-1) * alive).sum(-1)
    positions = td["next", "position"]
    reached = td["next", "terminated"].any(-2).squeeze(-1)
    m = population_metrics(
        returns=returns,
        positions=positions,
        reached_goal=reached,
        route_classes=env.route_class(positions),
        layout=POINT_LAYOUT,
        lengths=first_done + 1,
        cells=(5, 5),
    )
    assert m["success_rate"] == 0.5
    assert m["routes"] == 3 and m["routes_successful"] == 2
    assert m["coverage"] == pytest.approx(2 / 25), "the goal reachers share a cell, the trapped ones another"
    assert m["median_return"] == pytest.approx(sorted(returns.tolist())[1])
    assert m["min_pairwise_distance"] < 1.0 < m["mean_pairwise_distance"], "the two greedy agents overlap"
    assert 2.0 < m["vendi_score"] < 4.0
    assert all(math.isfinite(v) for v in m.values())
