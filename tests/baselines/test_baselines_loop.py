"""DvD-PPO and QD-PPO iterations on POINT with the library pieces wired as a recipe wires them."""

from __future__ import annotations

import pytest
import torch
from helpers import collect_point_batch, make_critic, make_net, make_point_agents
from tensordict import TensorDict
from torchrl.envs import RewardSum, TransformedEnv

from torchrl_htse.baselines.dvd import DvDBandit, DvDLoss
from torchrl_htse.baselines.qd import (
    AgentPool,
    OutcomeArchive,
    outcome_novelty_reward,
    replacement_slots,
    rollout_outcomes,
)
from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import PopulationModule, make_population_actor
from torchrl_htse.population import PopulationPPO, SharedCritic, rollout_returns

N, E, T = 4, 4, 100  # POINT episodes last 200 steps: outcomes from the second batch on


def make_collector(actor, iterations: int) -> PopulationCollector:
    return PopulationCollector(
        TransformedEnv(PointEnv((N, E), seed=0), RewardSum()), actor, frames_per_batch=N * E * T,
        total_frames=N * E * T * iterations, eval_env=PointEnv((N, 1), seed=1),
    )  # fmt: skip


def test_dvd_ppo_iterations_with_the_adaptive_lambda():
    torch.manual_seed(0)
    actor = make_population_actor([make_net() for _ in range(N)], PointEnv(1).action_spec_unbatched)
    critic = PopulationModule([make_critic() for _ in range(N)])
    dvd = DvDLoss(actor, coef=0.01, num_states=20)
    ppo = PopulationPPO(actor, critic, num_epochs=2, minibatch_size=64, extra_loss=dvd)
    bandit = DvDBandit((0.0, 0.5), warmup=1, lookback=1, seed=0)
    collector = make_collector(actor, iterations=3)
    for data in collector:
        dvd.coef = bandit.sample()
        stats = ppo.update(data)
        collector.update_policy_weights_()
        returns = rollout_returns(collector.evaluate(seed=0))[:, 0]
        bandit.update(returns.max().item())
        assert torch.isfinite(stats["log_det"]).all()  # reported with the loss
        torch.testing.assert_close(stats["loss_diversity"], -dvd.coef * stats["log_det"])
    collector.shutdown()
    assert len(bandit.history) == 3 and bandit.history[-1][2] is not None


def test_qd_ppo_iterations_with_pareto_selection():
    torch.manual_seed(0)
    actor = make_population_actor([make_net() for _ in range(N)], PointEnv(1).action_spec_unbatched)
    critic = SharedCritic([make_critic(), make_critic()], groups=[0, 0, 1, 1])  # quality, diversity
    ppo = PopulationPPO(actor, critic, num_epochs=2, minibatch_size=64)
    archive, pool = OutcomeArchive(2, k=5), AgentPool()
    population = ppo.actor_population
    collector = make_collector(actor, iterations=3)
    for data in collector:
        novelty = outcome_novelty_reward(data, archive)  # every agent's outcomes join the archive
        diverse = (critic.groups == 1).view(-1, 1, 1, 1)
        data["next", "reward"] = torch.where(diverse, novelty, data["next", "reward"])
        ppo.update(data)
        collector.update_policy_weights_()
        rollout = collector.evaluate(seed=0)
        ids = pool.add(
            population.params.data, rollout_returns(rollout)[:, 0], rollout_outcomes(rollout)[:, 0]
        )
        current = ids.tolist()  # the trained agents are new entries of the pool
        selected = pool.select(N, archive)
        for slot, agent_id in replacement_slots(current, selected.tolist()):
            ppo.reset_agent(slot, actor=pool.get(agent_id))
            current[slot] = agent_id
        collector.update_policy_weights_()
        critic.set_groups(torch.randperm(N) % 2)  # halves drawn afresh each iteration
    collector.shutdown()
    assert len(pool) == 3 * N and len(archive) > 0
    assert sorted(current) == sorted(selected.tolist())
    for slot, agent_id in enumerate(current):  # the population holds the selected agents' parameters
        torch.testing.assert_close(population.get_agent(slot), pool.get(agent_id).to(torch.float32))


def make_agents(seed: int):
    return make_point_agents(N, seed)


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, 32] (random initial policies)."""
    actor, _ = make_agents(seed=11)
    return collect_point_batch(actor, N, E, 32)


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
