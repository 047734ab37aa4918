"""Tests of the baseline trainer pieces: fresh populations, DvD-PPO's population and lambda, QD-PPO's critics and selection."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.baselines.dvd import DvDConfig, DvDLambda, make_dvd_population
from torchrl_htse.baselines.qd import ParetoSelection, QDConfig, draw_halves, make_qd_population
from torchrl_htse.experiment import (
    PopulationConfig,
    RecipeRun,
    config_from_dict,
    make_policy_nets,
    make_population,
)
from torchrl_htse.tasks import get_task

SMALL = {
    "num_agents": 4,
    "envs_per_agent": 2,
    "steps_per_iteration": 16,
    "minibatch_size": 16,
    "ppo_epochs": 1,
}


def hand_made_evaluation(returns, outcomes) -> SimpleNamespace:
    """What ParetoSelection reads of an evaluation: the returns and a rollout [N, 1, T] ending at ``outcomes``."""
    outcomes = torch.as_tensor(outcomes, dtype=torch.float32)
    n = outcomes.shape[0]
    position = torch.zeros(n, 1, 3, 2)
    position[:, 0, 1] = outcomes  # the episodes end at t = 1; t = 2 is masked out
    mask = torch.tensor([True, True, False]).expand(n, 1, 3)
    rollout = TensorDict({"next": {"position": position}, "collector": {"mask": mask}}, batch_size=[n, 1, 3])
    return SimpleNamespace(returns=torch.as_tensor(returns, dtype=torch.float32), rollout=rollout)


# -- shared pieces ----------------------------------------------------------------------------------------
def test_policy_nets_are_fresh_and_fit_the_task():
    torch.manual_seed(0)
    nets = make_policy_nets(PopulationConfig(num_agents=3, env="maze"))
    assert len(nets) == 3
    first = next(iter(nets[0].parameters()))
    second = next(iter(nets[1].parameters()))
    assert not torch.equal(first, second), "each agent draws its own weights"
    out = nets[2](
        TensorDict(observation=torch.zeros(7, get_task("maze").dims()["observation"]), batch_size=[7])
    )
    assert out["loc"].shape == (7, 2) and (out["scale"] > 0).all()
    with pytest.raises(ValueError, match="num_cells"):
        make_policy_nets(PopulationConfig(), num_cells=(64, 0))


def test_fresh_population_keeps_htse_ppo_settings():
    cfg = PopulationConfig(**SMALL, lr=1e-3, gamma=0.9, gae_lambda=0.8)
    reference = make_population(cfg, make_policy_nets(cfg))
    population = make_population(cfg)  # fresh agents, as the baselines start
    for ppo in (reference.ppo, population.ppo):
        assert (ppo.minibatch_size, ppo.num_epochs) == (cfg.minibatch_size, cfg.ppo_epochs)
        assert ppo.optimizer.param_groups[0]["lr"] == cfg.lr
        assert float(ppo.advantage_module.gamma) == pytest.approx(cfg.gamma)
        assert float(ppo.advantage_module.lmbda) == pytest.approx(cfg.gae_lambda)
    assert population.ppo.extra_loss is None and population.ppo.shared_critic is None
    assert population.collector.eval_env.batch_size == reference.collector.eval_env.batch_size
    reference.collector.shutdown()
    population.collector.shutdown()


def test_shared_critic_optimizer_is_checkpointed():
    torch.manual_seed(0)
    cfg = QDConfig(**SMALL)
    population = make_qd_population(cfg)
    population.ppo.update(next(iter(population.collector)))
    state = population.state_dict()
    assert "critic_optimizer" in state
    fresh = make_qd_population(cfg)
    fresh.load_state_dict(state)
    for a, b in zip(population.ppo.parameters(), fresh.ppo.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    saved = population.ppo.critic_optimizer.state_dict()["state"]
    loaded = fresh.ppo.critic_optimizer.state_dict()["state"]
    assert saved.keys() == loaded.keys()
    for key in saved:
        for name, value in saved[key].items():
            torch.testing.assert_close(loaded[key][name], value)
    assert torch.equal(fresh.ppo.shared_critic.groups, population.ppo.shared_critic.groups)
    population.collector.shutdown()
    fresh.collector.shutdown()


def test_resume_drops_selection_rows_after_the_checkpoint(tmp_path):
    run = RecipeRun(PopulationConfig(runs=tmp_path, iterations=5), "r")
    for i in range(1, 5):
        run.log(i, {"select/kept": 1.0}, file="selections.csv")
        if i == 2:
            run.save({"iteration": 2})
    RecipeRun(PopulationConfig(resume=run.path), "r").resume_state()
    assert (run.path / "selections.csv").read_text().splitlines() == [
        "iteration,select/kept",
        "1,1.0",
        "2,1.0",
    ]


# -- DvD-PPO ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"), [("dvd_lambda", -0.1), ("lambda_arms", (0.5,)), ("dvd_states", 1)]
)
def test_dvd_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        DvDConfig(**{field: value}).validate()


def test_dvd_config_round_trips_through_json(tmp_path):
    cfg = DvDConfig(adaptive_lambda=True, lambda_arms=(0.0, 0.1, 0.5), runs=tmp_path)
    saved = json.loads((RecipeRun(cfg, "d").path / "config.json").read_text())
    assert config_from_dict(DvDConfig, saved) == cfg


def test_dvd_population_adds_the_weighted_log_det_to_the_update():
    torch.manual_seed(0)
    population, dvd = make_dvd_population(DvDConfig(**SMALL, dvd_states=8))
    assert population.ppo.extra_loss is dvd and dvd.coef == 0.01 and dvd.num_states == 8
    batch = next(iter(population.collector))
    stats = population.ppo.update(batch.clone())
    assert torch.isfinite(stats["log_det"]).all() and (stats["kernel_mean"] < 1).all()
    torch.testing.assert_close(stats["loss_diversity"], -0.01 * stats["log_det"])
    dvd.coef = 0.0  # what the bandit's arm 0 does: the term is off
    stats = population.ppo.update(batch.clone())
    assert (stats["loss_diversity"] == 0).all()
    population.collector.shutdown()


def test_dvd_lambda_fixed_never_evaluates():
    schedule = DvDLambda(DvDConfig(dvd_lambda=0.1), eval_seed=1)
    assert [schedule.sample() for _ in range(3)] == [0.1] * 3
    schedule.update(collector=None)  # no bandit: nothing is evaluated
    assert schedule.arm_counts() == {}


def test_dvd_lambda_bandit_learns_from_the_best_return_and_resumes():
    cfg = DvDConfig(adaptive_lambda=True)
    schedule = DvDLambda(cfg, eval_seed=1)
    for best in [1.0, 3.0, 2.0]:
        assert schedule.sample() in (0.0, 0.5)
        schedule.update(None, SimpleNamespace(returns=torch.tensor([best - 5.0, best, best - 1.0])))
    assert [score for _, score, _ in schedule.bandit.history] == [1.0, 3.0, 2.0]
    assert sum(schedule.arm_counts().values()) == 3
    again = DvDLambda(cfg, eval_seed=1)
    again.load_state_dict(schedule.state_dict())
    assert [again.sample() for _ in range(10)] == [schedule.sample() for _ in range(10)]


# -- QD-PPO -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"), [("novelty_k", 0), ("pool_capacity", 7), ("archive_capacity", 10)]
)
def test_qd_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        QDConfig(num_agents=4, **{field: value}).validate()


def test_halves_are_balanced_and_seeded():
    groups = draw_halves(10, torch.Generator().manual_seed(3))
    assert sorted(groups.tolist()) == [0] * 5 + [1] * 5
    assert torch.equal(groups, draw_halves(10, torch.Generator().manual_seed(3)))
    assert int((draw_halves(5) == 0).sum()) == 3, "the quality half gets the odd agent"
    with pytest.raises(ValueError, match="num_agents"):
        draw_halves(1)


def test_qd_population_has_a_quality_and_a_diversity_critic():
    population = make_qd_population(QDConfig(**SMALL))
    critic = population.ppo.shared_critic
    assert critic.num_groups == 2 and sorted(critic.groups.tolist()) == [0, 0, 1, 1]
    assert population.ppo.critic_optimizer is not None
    population.collector.shutdown()


def test_novelty_reward_replaces_the_diversity_half_only():
    torch.manual_seed(0)
    cfg = QDConfig(**{**SMALL, "steps_per_iteration": 200})  # POINT episodes end at step 200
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
    cfg = QDConfig(**SMALL)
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
    cfg = QDConfig(**SMALL)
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


def test_the_learners_return_counts_episodes_that_began_in_an_earlier_batch():
    """POINT's episodes (200 steps) span two 100-step batches: without RewardSum every return was NaN."""
    cfg = PopulationConfig(**{**SMALL, "steps_per_iteration": 100})
    population = make_population(cfg)
    batches = iter(population.collector)
    first = population.ppo.update(next(batches))["return"]
    second = population.ppo.update(next(batches))["return"]
    population.collector.shutdown()
    assert first.isnan().all(), "no episode has ended after 100 of 200 steps"
    assert torch.isfinite(second).all() and (second < 0).all(), second
