"""QD-PPO pieces: outcome archive and novelty, Pareto selection over past agents, shared critics."""

from __future__ import annotations

import math
from dataclasses import asdict
from types import SimpleNamespace

import pytest
import torch
from helpers import collect_point_batch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import ValueOperator

from torchrl_htse.baselines.qd import (
    AgentPool,
    OutcomeArchive,
    ParetoSelection,
    QDConfig,
    crowding_distance,
    episode_outcomes,
    knn_novelty,
    make_qd_population,
    non_dominated_sort,
    outcome_novelty_reward,
    pareto_order,
    replacement_slots,
)
from torchrl_htse.baselines.qd._reference import (
    ReferenceAgentPool,
    ReferenceParetoSelection,
    reference_crowding_distance,
    reference_non_dominated_sort,
    reference_pareto_order,
)
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import PopulationModule, make_population_actor
from torchrl_htse.population import PopulationPPO, SharedCritic

N, E, T = 4, 4, 32


# --- archive and novelty -----------------------------------------------------------------------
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


# --- Pareto selection --------------------------------------------------------------------------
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


# --- shared critics ----------------------------------------------------------------------------
def make_net() -> TensorDictModule:
    mlp = nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 4), NormalParamExtractor())
    return TensorDictModule(mlp, ["observation"], ["loc", "scale"])


def make_critic() -> ValueOperator:
    return ValueOperator(nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 1)), ["observation"])


def make_agents(seed: int):
    torch.manual_seed(seed)
    nets = [make_net() for _ in range(N)]
    critics = [make_critic() for _ in range(N)]
    return make_population_actor(nets, PointEnv(1).action_spec_unbatched), critics


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    actor, _ = make_agents(seed=11)
    return collect_point_batch(actor, N, E, T)


def test_shared_critic_values_each_agent_with_its_group_and_gradients_stay_in_the_group():
    critic = SharedCritic([make_critic() for _ in range(2)], groups=[1, 0, 1, 1])
    td = TensorDict(observation=torch.randn(N, 5, 6), batch_size=[N, 5])
    values = critic(td.clone())["state_value"]
    for i, g in enumerate([1, 0, 1, 1]):
        torch.testing.assert_close(values[i], critic.group_module(g)(td[i].clone())["state_value"])
    values[1].sum().backward()  # agent 1 is alone in group 0
    weight = critic.critics.params["module", "0", "weight"]
    assert weight.grad[0].abs().sum() > 0 and (weight.grad[1] == 0).all()
    assert critic.agents_of(1) == [0, 2, 3]
    critic.set_groups([0, 0, 1, 1])  # agent 0 moves to critic 0
    moved = critic(td.clone())["state_value"][0]
    torch.testing.assert_close(moved, critic.group_module(0)(td[0].clone())["state_value"])
    with pytest.raises(ValueError, match="groups"):
        critic.set_groups([0, 2, 1, 1])
    with pytest.raises(ValueError, match="groups"):
        critic.set_groups([0, 1])


def test_one_group_per_agent_without_clipping_equals_per_agent_critics(batch):
    results = []
    for shared in (False, True):
        actor, critics = make_agents(seed=1)
        critic = SharedCritic(critics, groups=list(range(N))) if shared else PopulationModule(critics)
        ppo = PopulationPPO(
            actor, critic, num_epochs=2, minibatch_size=32, max_grad_norm=None,
            generator=torch.Generator().manual_seed(0),
        )  # fmt: skip
        ppo.update(batch.clone())
        value = critic.critics.params.data if shared else critic.params.data
        results.append((ppo.actor_population.params.data.clone(), value.clone()))
    torch.testing.assert_close(results[0][0], results[1][0])
    torch.testing.assert_close(results[0][1], results[1][1])


def test_two_shared_critics_learn_from_their_own_groups_only(batch):
    groups = [0, 1, 0, 1]

    def train(data):
        actor, critics = make_agents(seed=2)
        critic = SharedCritic(critics[:2], groups=groups)
        ppo = PopulationPPO(
            actor, critic, num_epochs=2, minibatch_size=32, generator=torch.Generator().manual_seed(0)
        )
        initial = critic.critics.params.data.clone()
        ppo.update(data)
        return ppo, initial, critic.critics.params.data.clone(), ppo.actor_population.params.data.clone()

    ppo, initial, critic_a, actor_a = train(batch.clone())
    assert (critic_a[0] != initial[0]).any() and (critic_a[1] != initial[1]).any()
    assert ppo.critic_optimizer is not None and ppo.critic_optimizer.num_agents == 2
    changed = batch.clone()
    changed["next", "reward"][[1, 3]] = changed["next", "reward"][[1, 3]] * -3.0 + 1.0  # group 1's rewards
    _, _, critic_b, actor_b = train(changed)
    assert (critic_a[0] == critic_b[0]).all() and (critic_a[1] != critic_b[1]).any()
    for i in (0, 2):
        assert (actor_a[i] == actor_b[i]).all()
    for i in (1, 3):
        assert (actor_a[i] != actor_b[i]).any()


def test_reset_agent_with_shared_critics_resets_the_actor_only(batch):
    actor, critics = make_agents(seed=3)
    critic = SharedCritic(critics[:2], groups=[0, 0, 1, 1])
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64)
    ppo.update(batch.clone())
    before = critic.critics.params.data.clone()
    new_actor = make_net()
    ppo.reset_agent(2, actor=new_actor)
    torch.testing.assert_close(ppo.actor_population.get_agent(2), TensorDict.from_module(new_actor).data)
    torch.testing.assert_close(critic.critics.params.data, before)
    for p in ppo.optimizer.state:
        assert ppo.optimizer.agent_steps(p)[2] == 0 and ppo.optimizer.agent_steps(p)[0] > 0
    for p in ppo.critic_optimizer.state:
        assert (ppo.critic_optimizer.agent_steps(p) > 0).all()
    with pytest.raises(ValueError, match="critic"):
        ppo.reset_agent(2, critic=make_critic())
    with pytest.raises(ValueError, match="critic"):
        PopulationPPO(actor, SharedCritic(critics[:2], groups=[0, 1, 0]))


def test_qd_iteration_with_novelty_reward_and_selection(batch):
    """One QD-PPO iteration on hand-sized pieces: novelty reward for group 1, update, pool, selection."""
    actor, critics = make_agents(seed=4)
    critic = SharedCritic(critics[:2], groups=[0, 0, 1, 1])
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64)
    archive, pool = OutcomeArchive(2, k=3), AgentPool()
    data = batch.clone()
    novelty = outcome_novelty_reward(data, archive)
    assert len(archive) == int(data["next", "done"].sum())
    diverse = (critic.groups == 1).view(-1, 1, 1, 1)
    data["next", "reward"] = torch.where(diverse, novelty, data["next", "reward"])
    stats = ppo.update(data)
    assert torch.isfinite(stats["loss_critic"]).all()
    population = ppo.actor_population
    current = pool.add(population.params.data, torch.randn(N), torch.randn(N, 2))
    selected = pool.select(N, archive)
    assert replacement_slots(current.tolist(), selected.tolist()) == []  # nothing else seen yet


def test_novelty_reward_refuses_an_archive_smaller_than_the_batch():
    with pytest.raises(ValueError, match="capacity"):
        outcome_novelty_reward(hand_batch(), OutcomeArchive(2, capacity=2))


# --- the fast selection against today's reference ------------------------------------------------
def tied_values(generator: torch.Generator, shape: tuple[int, ...], levels: int) -> torch.Tensor:
    """Values on a grid of ``levels`` steps: many exact ties, as equal returns or equal final positions give."""
    return torch.randint(levels, shape, generator=generator).float() / levels


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 3),
    st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3), st.integers(-3, 3)), min_size=0, max_size=40),
)
def test_pareto_order_is_the_reference_s_with_ties(num_objectives, values):
    points = torch.tensor(values, dtype=torch.float32).reshape(-1, 3)[:, :num_objectives]
    fronts = non_dominated_sort(points)
    assert torch.equal(fronts, reference_non_dominated_sort(points))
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


def evaluation_ending_at(returns: torch.Tensor, outcomes: torch.Tensor) -> SimpleNamespace:
    """What ParetoSelection reads of an evaluation: the returns and a rollout [N, 1, 2] ending at ``outcomes``."""
    n = outcomes.shape[0]
    position = outcomes.view(n, 1, 1, 2).expand(n, 1, 2, 2).clone()
    mask = torch.ones(n, 1, 2, dtype=torch.bool)
    rollout = TensorDict({"next": {"position": position}, "collector": {"mask": mask}}, batch_size=[n, 1, 2])
    return SimpleNamespace(returns=returns, rollout=rollout)


def train_a_step(ppo: PopulationPPO, weights: torch.Tensor) -> None:
    """One Adam step of every agent on a made-up loss: new parameters and some optimiser history."""
    params = ppo.actor_population.params
    ppo.optimizer.zero_grad()
    (params["module", "0", "2", "weight"] * weights).sum().backward()
    ppo.optimizer.step()


@pytest.mark.parametrize("pool_capacity", [None, 8])
def test_pareto_selection_is_the_reference_s_event_for_event(pool_capacity):
    """Same events and the same agents in every slot, optimiser states included; resuming from a
    checkpoint of the first version continues alike."""
    cfg = QDConfig(
        num_agents=4, envs_per_agent=2, steps_per_iteration=8, pool_capacity=pool_capacity, novelty_k=2
    )
    selections = []
    for kind in (ParetoSelection, ReferenceParetoSelection):
        torch.manual_seed(0)
        selections.append(kind(cfg, make_qd_population(cfg)))
    g = torch.Generator().manual_seed(2)
    for iteration in range(1, 13):
        outcomes, returns = tied_values(g, (6, 2), 6), tied_values(g, (4,), 6)
        weights = torch.randn(4, 64, 64, generator=g)
        if iteration == 7:  # resume the fast selection from the reference's checkpoint
            selections[0].load_state_dict(selections[1].state_dict())
        events = []
        for selection in selections:
            selection.archive.add(outcomes)  # the batch's outcomes, as the novelty reward adds them
            train_a_step(selection.population.ppo, weights)
            events.append(selection.select(iteration, evaluation_ending_at(returns, outcomes[:4])))
        assert events[0] == events[1]
        fast, reference = (s.population.ppo for s in selections)
        assert (fast.actor_population.params.data == reference.actor_population.params.data).all()
        for a, b in zip(fast.optimizer.state.values(), reference.optimizer.state.values(), strict=True):
            assert all(torch.equal(a[key], b[key]) for key in a)
    assert any(event.mutated for event in selections[0].events)
    assert all(event.to_dict() == asdict(event) for event in selections[0].events)  # selections.json
    for selection in selections:
        selection.population.collector.shutdown()
