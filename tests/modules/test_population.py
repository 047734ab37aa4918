"""PopulationModule: N stacked agents in one vmapped call, each equal to its own module, with per-agent
get, set and reset."""

from __future__ import annotations

import pytest
import torch
from helpers import constant_net, make_net, make_point_actor
from tensordict import TensorDict
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_htse.modules import PopulationModule

N, E = 3, 4


class TestPopulationModule:
    def test_matches_standalone_modules(self):
        torch.manual_seed(0)
        nets = [make_net() for _ in range(N)]
        population = PopulationModule(nets)
        for shape in ([N, E], [N, E, 5]):
            td = TensorDict(observation=torch.randn(*shape, 6), batch_size=shape)
            population(td)
            for i in range(N):
                ref = nets[i](td[i].select("observation").clone())
                torch.testing.assert_close(td["loc"][i], ref["loc"])
                torch.testing.assert_close(td["scale"][i], ref["scale"])

    def test_single_agent_matches_its_module_and_gets_gradients(self):
        net = make_net()
        population = PopulationModule([net])
        td = TensorDict(observation=torch.randn(1, E, 6), batch_size=[1, E])
        population(td)
        torch.testing.assert_close(td["loc"][0], net(td[0].select("observation").clone())["loc"])
        td["loc"].sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in population.parameters())

    def test_only_stacked_parameters_are_registered(self):
        population = PopulationModule([make_net() for _ in range(N)])
        params = list(population.parameters())
        assert params and all(p.shape[0] == N for p in params)
        assert sum(p.numel() for p in params) == N * sum(p.numel() for p in make_net().parameters())

    def test_gradient_of_one_agent_stays_in_its_slice(self):
        population = PopulationModule([make_net() for _ in range(N)])
        td = TensorDict(observation=torch.randn(N, E, 6), batch_size=[N, E])
        population(td)["loc"][1].sum().backward()
        for p in population.parameters():
            assert p.grad[1].abs().sum() > 0
            assert p.grad[0].abs().sum() == 0 and p.grad[2].abs().sum() == 0

    def test_set_get_reset_agent(self):
        population = PopulationModule([make_net() for _ in range(N)])
        before = population.params.data.clone()
        replacement = constant_net(0.25)
        population.set_agent(1, replacement)
        after = population.params.data.clone()
        assert (after[0] == before[0]).all() and (after[2] == before[2]).all()
        torch.testing.assert_close(population.get_agent(1), TensorDict.from_module(replacement).data)
        # get_agent returns a copy
        population.get_agent(1).apply_(lambda x: x.fill_(7.0))
        assert not (population.params.data[1] == 7.0).any()
        # agent_module is a standalone module with agent 1's weights
        standalone = population.agent_module(1)
        obs = TensorDict(observation=torch.randn(E, 6), batch_size=[E])
        assert torch.allclose(standalone(obs)["loc"], torch.full((E, 2), 0.25))
        population.reset_agent(1)
        reset = population.params.data
        assert (reset[1] != after[1]).any()
        assert (reset[0] == before[0]).all() and (reset[2] == before[2]).all()

    def test_reset_agent_keeps_buffers(self):
        nets = [make_net() for _ in range(N)]
        for i, net in enumerate(nets):  # a per-agent buffer, like a fixed latent z
            net.module.register_buffer("z", torch.full((2,), float(i)))
        population = PopulationModule(nets)
        before = population.params.data.clone()
        population.reset_agent(2)
        assert (population.params.data[2]["module", "z"] == 2.0).all()
        assert (
            population.params.data[2]["module", "0", "weight"] != before[2]["module", "0", "weight"]
        ).any()

    def test_set_agent_accepts_a_module_containing_the_network(self):
        actor, _ = make_point_actor()
        single, _ = make_point_actor(num_agents=1)
        inner = single.module[0].agent_module(0)
        # a single-agent ProbabilisticActor around the same network architecture
        single_actor = ProbabilisticActor(inner, ["loc", "scale"], distribution_class=TanhNormal)
        population = actor.module[0]
        population.set_agent(2, single_actor)
        torch.testing.assert_close(population.get_agent(2), TensorDict.from_module(inner).data)

    def test_bad_input_fails_early(self):
        population = PopulationModule([make_net() for _ in range(N)])
        with pytest.raises(ValueError, match="num_agents=3"):
            population(TensorDict(observation=torch.randn(N + 1, 6), batch_size=[N + 1]))
        with pytest.raises(ValueError, match="agent"):
            population.get_agent(N)
        with pytest.raises(ValueError, match="source"):
            population.set_agent(0, nn.Linear(6, 3))
        with pytest.raises(ValueError, match="modules"):
            PopulationModule([])
        with pytest.raises(ValueError, match=r"modules\[1\]"):
            PopulationModule([make_net(), make_net(obs_dim=5)])
        with pytest.raises(ValueError, match="num_agents"):
            PopulationModule.from_factory(make_net, 0)
