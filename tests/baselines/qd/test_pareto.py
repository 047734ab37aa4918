"""Pareto fronts, crowding distance and pareto_order, against brute force and the reference."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import tied_values
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_htse.baselines.qd import crowding_distance, non_dominated_sort, pareto_order
from torchrl_htse.baselines.qd._reference import (
    reference_crowding_distance,
    reference_non_dominated_sort,
    reference_pareto_order,
)


def brute_force_fronts(points: torch.Tensor) -> list[int]:
    remaining, fronts, rank = set(range(len(points))), [-1] * len(points), 0
    while remaining:
        front = [
            i for i in remaining
            if not any((points[j] >= points[i]).all() and (points[j] > points[i]).any() for j in remaining)
        ]  # fmt: skip
        for i in front:
            fronts[i] = rank
        remaining -= set(front)
        rank += 1
    return fronts


def test_fronts_and_crowding_on_hand_made_points():
    points = torch.tensor(
        [[5.0, 0.0], [0.0, 5.0], [3.0, 3.0], [3.0, 3.0], [2.0, 1.0], [1.0, 2.0], [0.0, 0.0], [4.0, 1.0]]
    )
    fronts = non_dominated_sort(points)
    # front 0: (5,0) (0,5) (3,3) (3,3) (4,1) -- equal points do not dominate each other, (4,1) trades off
    # against (5,0) and (3,3); front 1: (2,1) (1,2), dominated by (3,3); front 2: (0,0)
    assert fronts.tolist() == [0, 0, 0, 0, 1, 1, 2, 0]
    assert fronts.tolist() == brute_force_fronts(points)
    crowding = crowding_distance(points, fronts)
    # front 0 sorted by x: (0,5) (3,3) (3,3) (4,1) (5,0); range 5 in both objectives
    assert math.isinf(crowding[0]) and math.isinf(crowding[1])
    torch.testing.assert_close(crowding[7], torch.tensor((5 - 3) / 5 + (3 - 0) / 5, dtype=torch.float64))
    # front 1: two members -> both extremes
    assert math.isinf(crowding[4]) and math.isinf(crowding[5])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=1, max_size=25))
def test_non_dominated_sort_matches_brute_force(values):
    points = torch.tensor(values, dtype=torch.float32)
    assert non_dominated_sort(points).tolist() == brute_force_fronts(points)
    order = pareto_order(points)
    assert sorted(order.tolist()) == list(range(len(values)))
    fronts = non_dominated_sort(points)[order]
    assert (fronts[1:] >= fronts[:-1]).all()  # whole fronts in order


def test_pareto_order_takes_whole_fronts_then_the_most_isolated():
    points = torch.tensor([[0.0, 10.0], [10.0, 0.0], [5.0, 5.0], [6.0, 4.5], [1.0, 1.0], [0.0, 0.0]])
    # front 0: 0, 1, 2, 3 (extremes 0 and 1 first, then by crowding); front 1: 4; front 2: 5
    order = pareto_order(points).tolist()
    assert order[:2] == [0, 1] and set(order[2:4]) == {2, 3} and order[4:] == [4, 5]
    crowding = crowding_distance(points, non_dominated_sort(points))
    assert crowding[order[2]] >= crowding[order[3]]


def assert_fronts_follow_dominance(points: torch.Tensor, fronts: torch.Tensor) -> None:
    """The fronts by the definition: nothing in a front or after dominates its members, front f - 1 does."""
    a, b = points.unsqueeze(1), points.unsqueeze(0)
    dominates = (a >= b).all(-1) & (a > b).any(-1)  # [i, j]: i dominates j
    for j in range(points.shape[0]):
        dominators = fronts[dominates[:, j]]
        assert (dominators < fronts[j]).all()
        assert fronts[j] == 0 or (dominators == fronts[j] - 1).any()


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 3),
    st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3), st.integers(-3, 3)), min_size=0, max_size=40),
)
def test_pareto_order_is_the_reference_s_with_ties(num_objectives, values):
    points = torch.tensor(values, dtype=torch.float32).reshape(-1, 3)[:, :num_objectives]
    fronts = non_dominated_sort(points)
    assert torch.equal(fronts, reference_non_dominated_sort(points))
    assert_fronts_follow_dominance(points, fronts)
    assert torch.equal(crowding_distance(points, fronts), reference_crowding_distance(points, fronts))
    assert torch.equal(pareto_order(points), reference_pareto_order(points))


@pytest.mark.parametrize("levels", [5, 50, 2**20])
def test_pareto_order_is_the_reference_s_on_large_pools(levels):
    g = torch.Generator().manual_seed(levels)
    points = torch.cat([tied_values(g, (3000, 2), levels), torch.tensor([[-0.0, 0.0], [0.0, -0.0]])])
    fronts = non_dominated_sort(points)
    assert torch.equal(fronts, reference_non_dominated_sort(points))
    assert torch.equal(crowding_distance(points, fronts), reference_crowding_distance(points, fronts))
    assert torch.equal(pareto_order(points), reference_pareto_order(points))
