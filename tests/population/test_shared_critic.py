"""SharedCritic: each agent valued by its group's critic, gradients kept in the group, and PopulationPPO
training and resetting agents with shared critics."""

from __future__ import annotations

import pytest
import torch
from helpers import collect_point_batch, make_critic, make_net, make_point_agents
from tensordict import TensorDict

from torchrl_htse.modules import PopulationModule
from torchrl_htse.population import PopulationPPO, SharedCritic

N, E, T = 4, 4, 32


def make_agents(seed: int):
    return make_point_agents(N, seed)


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
