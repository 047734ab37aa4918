"""make_policy_nets and make_population: fresh agents that fit the task, HTSE's PPO settings for every
population, its state (shared critics' optimiser included), returns of episodes across batches."""

from __future__ import annotations

import pytest
import torch
from helpers import SMALL_POPULATION
from tensordict import TensorDict

from torchrl_htse.baselines.qd import QDConfig, make_qd_population
from torchrl_htse.experiment import PopulationConfig, make_policy_nets, make_population
from torchrl_htse.tasks import get_task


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
    cfg = PopulationConfig(**SMALL_POPULATION, lr=1e-3, gamma=0.9, gae_lambda=0.8)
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
    cfg = QDConfig(**SMALL_POPULATION)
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


def test_the_learners_return_counts_episodes_that_began_in_an_earlier_batch():
    """POINT's episodes (200 steps) span two 100-step batches: without RewardSum every return was NaN."""
    cfg = PopulationConfig(**{**SMALL_POPULATION, "steps_per_iteration": 100})
    population = make_population(cfg)
    batches = iter(population.collector)
    first = population.ppo.update(next(batches))["return"]
    second = population.ppo.update(next(batches))["return"]
    population.collector.shutdown()
    assert first.isnan().all(), "no episode has ended after 100 of 200 steps"
    assert torch.isfinite(second).all() and (second < 0).all(), second
