"""QD-PPO's trainer pieces: QDConfig, the halves, make_qd_population and ParetoSelection (also against the
reference, event for event)."""

from __future__ import annotations

import json
from dataclasses import asdict
from types import SimpleNamespace

import pytest
import torch
from helpers import SMALL_POPULATION, tied_values
from tensordict import TensorDict

from torchrl_htse.baselines.qd import ParetoSelection, QDConfig, draw_halves, make_qd_population
from torchrl_htse.baselines.qd._reference import ReferenceParetoSelection
from torchrl_htse.population import PopulationPPO


def hand_made_evaluation(returns, outcomes) -> SimpleNamespace:
    """What ParetoSelection reads of an evaluation: the returns and a rollout [N, 1, T] ending at ``outcomes``."""
    outcomes = torch.as_tensor(outcomes, dtype=torch.float32)
    n = outcomes.shape[0]
    position = torch.zeros(n, 1, 3, 2)
    position[:, 0, 1] = outcomes  # the episodes end at t = 1; t = 2 is masked out
    mask = torch.tensor([True, True, False]).expand(n, 1, 3)
    rollout = TensorDict({"next": {"position": position}, "collector": {"mask": mask}}, batch_size=[n, 1, 3])
    return SimpleNamespace(returns=torch.as_tensor(returns, dtype=torch.float32), rollout=rollout)


@pytest.mark.parametrize(
    ("field", "value"), [("novelty_k", 0), ("pool_capacity", 7), ("archive_capacity", 10)]
)
def test_qd_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        QDConfig(num_agents=4, **{field: value}).validate()


def test_a_cuda_default_device_without_cuda_is_refused_before_any_tensor(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # as on a CPU-only machine, on any machine
    with torch.device("cuda"), pytest.raises(ValueError, match=r"^torch's default device \(.*: use 'cpu'"):
        make_qd_population(QDConfig(**SMALL_POPULATION))


def test_halves_are_balanced_and_seeded():
    groups = draw_halves(10, torch.Generator().manual_seed(3))
    assert sorted(groups.tolist()) == [0] * 5 + [1] * 5
    assert torch.equal(groups, draw_halves(10, torch.Generator().manual_seed(3)))
    assert int((draw_halves(5) == 0).sum()) == 3, "the quality half gets the odd agent"
    with pytest.raises(ValueError, match="num_agents"):
        draw_halves(1)


def test_qd_population_has_a_quality_and_a_diversity_critic():
    population = make_qd_population(QDConfig(**SMALL_POPULATION))
    critic = population.ppo.shared_critic
    assert critic.num_groups == 2 and sorted(critic.groups.tolist()) == [0, 0, 1, 1]
    assert population.ppo.critic_optimizer is not None
    population.collector.shutdown()


def test_novelty_reward_replaces_the_diversity_half_only():
    torch.manual_seed(0)
    cfg = QDConfig(**{**SMALL_POPULATION, "steps_per_iteration": 200})  # POINT episodes end at step 200
    population = make_qd_population(cfg)
    selection = ParetoSelection(cfg, population)
    batch = next(iter(population.collector))
    task_reward = batch["next", "reward"].clone()
    stats = selection.novelty_reward(batch)
    done = batch["next", "done"]
    assert stats["train/episodes_ended"] == done.sum() == len(selection.archive) == 8
    diverse = selection.critic.agents_of(1)
    quality = selection.critic.agents_of(0)
    torch.testing.assert_close(batch["next", "reward"][quality], task_reward[quality])
    novelty = batch["next", "reward"][diverse]
    assert (novelty[~done[diverse]] == 0).all() and (novelty[done[diverse]] > 0).all()
    assert stats["train/novelty_mean"] > 0
    population.collector.shutdown()


def test_pareto_selection_brings_back_dominating_agents():
    torch.manual_seed(0)
    cfg = QDConfig(**SMALL_POPULATION)
    population = make_qd_population(cfg)
    selection = ParetoSelection(cfg, population)
    params = population.ppo.actor_population.params
    original = params.data.clone()
    outcomes = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
    event = selection.select(1, hand_made_evaluation([-1.0, -2.0, -3.0, -4.0], outcomes))
    assert sorted(event.selected) == [0, 1, 2, 3] and event.kept == [0, 1, 2, 3] and event.mutated == []

    with torch.no_grad():
        params.data.apply_(lambda p: p.add_(1.0))  # "training" that made every agent worse
    event = selection.select(2, hand_made_evaluation([-10.0, -20.0, -30.0, -40.0], outcomes))
    assert sorted(event.selected) == [0, 1, 2, 3], "same outcomes, higher returns: the first agents dominate"
    assert event.mutated == [0, 1, 2, 3] and event.kept == []
    assert sorted(agent for _, agent in event.replacements) == [0, 1, 2, 3] and event.pool_size == 8
    assert sorted(event.returns, reverse=True) == [-1.0, -2.0, -3.0, -4.0]
    for slot, agent in event.replacements:
        torch.testing.assert_close(population.ppo.actor_population.get_agent(slot), original[agent])
    assert sorted(event.quality + event.diversity) == [0, 1, 2, 3]
    assert len(event.quality) == len(event.diversity) == 2
    assert torch.equal(selection.critic.groups[event.diversity], torch.ones(2, dtype=torch.long))
    json.dumps([e.to_dict() for e in selection.events])  # selections.json
    assert set(event.scalars) == {"select/pool_size", "select/best_return", "select/mean_novelty"}

    again = ParetoSelection(cfg, make_qd_population(cfg))
    again.load_state_dict(selection.state_dict())
    assert torch.equal(again.pool.ids, selection.pool.ids) and again.events == selection.events
    assert torch.equal(again.generator.get_state(), selection.generator.get_state())
    population.collector.shutdown()
    again.population.collector.shutdown()


def test_pareto_selection_keeps_a_novel_agent_over_a_better_one():
    cfg = QDConfig(**SMALL_POPULATION)
    population = make_qd_population(cfg)
    selection = ParetoSelection(cfg, population)
    selection.archive.add(torch.zeros(20, 2))  # everything seen so far ended at the origin
    selection.select(1, hand_made_evaluation([-1.0, -1.0, -1.0, -1.0], torch.zeros(4, 2)))
    # the new agents: worse returns, but one ends far from everything seen
    event = selection.select(
        2, hand_made_evaluation([-5.0, -5.0, -5.0, -5.0], [[0.0, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    )
    assert 6 in event.selected, "the novel agent is on the first front"
    assert 2 in event.kept and 2 not in event.mutated
    assert max(event.novelty) == pytest.approx(5.0)
    population.collector.shutdown()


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
