"""AgentPool: selection on the Pareto fronts, capacity, replacement slots, and the reference's picks over
a run."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import tied_values
from tensordict import TensorDict

from torchrl_htse.baselines.qd import AgentPool, OutcomeArchive, knn_novelty, replacement_slots
from torchrl_htse.baselines.qd._reference import ReferenceAgentPool


def test_agent_pool_selects_n_on_the_fronts_and_keeps_ids():
    archive = OutcomeArchive(2, k=1)
    archive.add(torch.tensor([[0.0, 0.0], [10.0, 0.0]]))
    pool = AgentPool()
    params = TensorDict(w=torch.arange(5.0).unsqueeze(-1), batch_size=[5])
    returns = torch.tensor([5.0, 1.0, 4.0, 0.0, 3.0])
    outcomes = torch.tensor([[0.0, 0.0], [0.0, 9.0], [0.0, 1.0], [0.0, 1.0], [5.0, 5.0]])
    ids = pool.add(params, returns, outcomes)
    assert ids.tolist() == [0, 1, 2, 3, 4]
    # novelty (nearest archive outcome): 0, 9, 1, 1, 7.07 -> objectives (5,0) (1,9) (4,1) (0,1) (3,7.07)
    torch.testing.assert_close(
        pool.objectives(archive)[:, 1], torch.tensor([0.0, 9.0, 1.0, 1.0, math.hypot(5, 5)])
    )
    # front 0: 0, 1, 2, 4 (3 is dominated by 2); extremes 0 (best return) and 1 (most novel) first
    selected = pool.select(3, archive)
    assert selected.tolist()[:2] == [0, 1] and selected[2].item() in (2, 4) and len(selected) == 3
    assert pool.select(5, archive).tolist()[-1] == 3
    later = pool.add(params[:2], torch.tensor([9.0, 9.0]), torch.tensor([[20.0, 0.0], [0.0, 20.0]]))
    assert later.tolist() == [5, 6]
    assert pool.select(2, archive).tolist() == [6, 5]  # (9, 20) dominates (9, 10), which dominates the rest
    assert pool.get(6)["w"].item() == 1.0
    with pytest.raises(ValueError, match="num"):
        pool.select(8, archive)
    with pytest.raises(ValueError, match="returns"):
        pool.add(params[:1], torch.tensor([float("nan")]), outcomes[:1])


def test_agent_pool_capacity_keeps_the_best_in_pareto_order():
    archive = OutcomeArchive(1, k=1)
    archive.add(torch.zeros(1, 1))
    pool = AgentPool(capacity=3)
    pool.add(TensorDict(w=torch.arange(6.0), batch_size=[6]), torch.arange(6.0), torch.zeros(6, 1))
    assert pool.select(2, archive).tolist() == [5, 4]  # same novelty: return decides
    assert len(pool) == 3 and pool.ids.tolist() == [5, 4, 3]
    copy = AgentPool(capacity=3)
    copy.load_state_dict(pool.state_dict())
    assert copy.select(2, archive).tolist() == [5, 4] and copy.get(3)["w"].item() == 3.0


def test_replacement_slots_move_as_few_agents_as_possible():
    assert replacement_slots([0, 1, 2, 3], [3, 1, 2, 0]) == []
    assert replacement_slots([0, 1, 2, 3], [7, 2, 8, 0]) == [(1, 7), (3, 8)]
    with pytest.raises(ValueError, match="distinct"):
        replacement_slots([0, 1], [2, 2])
    with pytest.raises(ValueError, match="selected"):
        replacement_slots([0, 1], [2])


def run_pools(pools, *, iterations, archive_capacity=None, k=3, levels=8, reload_at=None, seed=0):
    """Drive pools side by side as QD-PPO does, yielding each iteration's selection of each and its objectives.

    Every iteration: outcomes join the archive (some iterations none), 6 agents join each pool, 6 are
    selected. Returns and outcomes are on a coarse grid, so ties and duplicate outcomes are common.
    """
    g = torch.Generator().manual_seed(seed)
    archive = OutcomeArchive(2, k=k, capacity=archive_capacity)
    for iteration in range(iterations):
        archive.add(tied_values(g, (int(torch.randint(0, 12, (1,), generator=g)), 2), levels))
        params = TensorDict(w=torch.randn(6, 3, generator=g), batch_size=[6])
        returns, outcomes = tied_values(g, (6,), levels), tied_values(g, (6, 2), levels)
        if iteration == reload_at:  # a resumed run: the archive and the pools from their state
            again = OutcomeArchive(2, k=k, capacity=archive_capacity)
            again.load_state_dict(archive.state_dict())
            archive = again
            for pool in pools:
                pool.load_state_dict(pool.state_dict())
        for pool in pools:
            pool.add(params, returns, outcomes)
        yield [(pool.select(6, archive), pool.objectives(archive)) for pool in pools]


@pytest.mark.parametrize(
    ("pool_capacity", "archive_capacity", "k", "reload_at"),
    [(None, None, 3, None), (20, None, 3, 7), (20, 40, 3, None), (12, None, 1, None), (30, None, 10, 3)],
)
def test_agent_pool_picks_are_the_reference_s_over_a_run(pool_capacity, archive_capacity, k, reload_at):
    fast, reference = AgentPool(capacity=pool_capacity), ReferenceAgentPool(capacity=pool_capacity)
    steps = run_pools(
        [fast, reference], iterations=25, archive_capacity=archive_capacity, k=k, reload_at=reload_at
    )
    for (ids, objectives), (ref_ids, ref_objectives) in steps:
        assert torch.equal(ids, ref_ids)
        assert torch.equal(objectives, ref_objectives)  # the novelty bit for bit
        assert torch.equal(fast.ids, reference.ids)
    for agent_id in fast.ids.tolist():
        assert torch.equal(fast.get(agent_id)["w"], reference.get(agent_id)["w"])


def test_agent_pool_novelty_follows_the_archive_it_is_given():
    g = torch.Generator().manual_seed(1)
    pool = AgentPool()
    pool.add(TensorDict(w=torch.zeros(5), batch_size=[5]), torch.zeros(5), torch.rand(5, 2, generator=g))
    first, second = OutcomeArchive(2, k=2), OutcomeArchive(2, k=2)
    first.add(torch.rand(9, 2, generator=g))
    second.add(torch.rand(4, 2, generator=g))
    for archive in (first, second, first, second):  # the remembered distances are the last archive's only
        expected = knn_novelty(pool.outcomes, archive.outcomes, k=2)
        assert torch.equal(pool.objectives(archive)[:, 1], expected)
    second.k = 3
    assert torch.equal(pool.objectives(second)[:, 1], knn_novelty(pool.outcomes, second.outcomes, k=3))
    assert pool.objectives(OutcomeArchive(2))[:, 1].tolist() == [0.0] * 5  # an empty archive: no novelty
