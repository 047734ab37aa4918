"""DvD-PPO's diversity term: the kernel and its log det, DvDLoss, and how it couples the agents in
PopulationPPO."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from helpers import collect_point_batch, make_net
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ValueOperator

from torchrl_htse.baselines.dvd import DvDLoss, dvd_kernel, dvd_log_det
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import LOC_BOUND, PopulationModule, make_population_actor
from torchrl_htse.population import PopulationPPO

N, E, T = 3, 4, 32


def det3(k: list[list[float]]) -> float:
    return (
        k[0][0] * (k[1][1] * k[2][2] - k[1][2] * k[2][1])
        - k[0][1] * (k[1][0] * k[2][2] - k[1][2] * k[2][0])
        + k[0][2] * (k[1][0] * k[2][1] - k[1][1] * k[2][0])
    )


def linear_policies(weights: list[float]) -> PopulationModule:
    """Deterministic 1-D policies a = w * s, one per weight, writing 'action'."""
    nets = []
    for w in weights:
        layer = nn.Linear(1, 1, bias=False)
        with torch.no_grad():
            layer.weight.fill_(w)
        nets.append(TensorDictModule(layer, ["observation"], ["action"]))
    return PopulationModule(nets)


def make_agents(num_agents: int = N, seed: int = 0):
    torch.manual_seed(seed)
    nets = [make_net() for _ in range(num_agents)]
    critics = [
        ValueOperator(nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 1)), ["observation"])
        for _ in range(num_agents)
    ]
    return make_population_actor(nets, PointEnv(1).action_spec_unbatched), PopulationModule(critics)


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, T] (random initial policies)."""
    actor, _ = make_agents(seed=11)
    return collect_point_batch(actor, N, E, T)


# --- kernel and log-det ------------------------------------------------------------------------
def test_kernel_and_log_det_match_a_hand_computed_case():
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])  # squared distances 1, 4, 5; 2 l^2 = D = 2
    a, b, c = math.exp(-0.5), math.exp(-2.0), math.exp(-2.5)
    expected = [[1.0, a, b], [a, 1.0, c], [b, c, 1.0]]
    torch.testing.assert_close(dvd_kernel(x), torch.tensor(expected))
    torch.testing.assert_close(dvd_log_det(x, jitter=0.0), torch.tensor(math.log(det3(expected))))
    # an explicit length scale: exp(-d^2 / (2 l^2)) with l = 2
    torch.testing.assert_close(dvd_kernel(x, length_scale=2.0)[0, 2], torch.tensor(math.exp(-4.0 / 8.0)))


def test_log_det_is_zero_for_far_agents_and_finite_for_identical_ones():
    far = torch.tensor([[0.0], [100.0], [200.0]])
    assert abs(dvd_log_det(far, jitter=0.0).item()) < 1e-6
    same = torch.ones(3, 4)
    value = dvd_log_det(same, jitter=1e-6)
    assert torch.isfinite(value) and value < -20  # log det(J + eps I) = log(eps^2 (3 + eps))
    torch.testing.assert_close(value, torch.tensor(math.log(1e-12 * (3 + 1e-6))))
    with pytest.raises(ValueError, match="jitter"):
        dvd_log_det(same, jitter=0.0)


def test_dvd_loss_matches_a_hand_computed_case():
    # a_i = w_i * s on states s = 1, 2: embeddings (0, 0), (1, 2), (-1, -2); squared distances 5, 5, 20
    policies = linear_policies([0.0, 1.0, -1.0])
    loss = DvDLoss(policies, coef=0.01, num_states=2, jitter=0.0)
    states = TensorDict(observation=torch.tensor([[1.0], [2.0]]), batch_size=[2])
    a, c = math.exp(-5.0 / 2), math.exp(-20.0 / 2)
    log_det = math.log(det3([[1.0, a, a], [a, 1.0, c], [a, c, 1.0]]))
    out = loss(states)
    torch.testing.assert_close(out["loss_diversity"], torch.tensor(-0.01 * log_det))
    torch.testing.assert_close(out["log_det"], torch.tensor(log_det))
    torch.testing.assert_close(out["kernel_mean"], torch.tensor((2 * a + c) / 3))
    loss.coef = 0.5
    torch.testing.assert_close(loss(states)["loss_diversity"], torch.tensor(-0.5 * log_det))


def test_embeddings_are_the_deterministic_actions_of_a_tanh_normal_actor():
    actor, _ = make_agents(seed=1)
    loss = DvDLoss(actor, num_states=5)
    states = TensorDict(observation=torch.randn(5, 6), batch_size=[5])
    embeddings = loss.embeddings(states)
    assert embeddings.shape == (N, 5 * 2)
    population = actor.module[0]
    for i in range(N):
        loc = population.agent_module(i)(states.clone())["loc"]
        action = torch.tanh(LOC_BOUND * torch.tanh(loc / LOC_BOUND))  # bounded location, then the squash
        torch.testing.assert_close(embeddings[i], action.reshape(-1))  # POINT actions in [-1, 1]


def test_states_are_shared_and_drawn_from_the_whole_batch():
    loss = DvDLoss(linear_policies([1.0, 2.0]), num_states=20, generator=torch.Generator().manual_seed(0))
    batch = TensorDict(observation=torch.arange(2 * 50.0).reshape(2, 50, 1), batch_size=[2, 50])  # [N, B]
    states = loss.sample_states(batch)
    values = states["observation"].flatten()
    assert states.batch_size == (20,) and values.unique().numel() == 20  # without replacement
    assert (values < 50).any() and (values >= 50).any()  # from both agents' experience
    embeddings = loss.embeddings(states)
    torch.testing.assert_close(embeddings[1], 2 * embeddings[0])  # the same states for every agent


def test_gradient_pushes_two_nearly_identical_agents_apart():
    torch.manual_seed(0)
    net = make_net()
    twin = make_net()
    with torch.no_grad():
        for p, q in zip(twin.parameters(), net.parameters()):
            p.copy_(q + 1e-3 * torch.randn_like(q))
    actor = make_population_actor([net, twin], PointEnv(1).action_spec_unbatched)
    loss = DvDLoss(actor, coef=0.01, num_states=20)
    states = TensorDict(observation=torch.randn(20, 6), batch_size=[20])
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-2)

    def gap() -> float:
        with torch.no_grad():
            e = loss.embeddings(states)
        return (e[0] - e[1]).norm().item()

    before, log_det_before = gap(), loss(states)["log_det"].item()
    for _ in range(30):
        optimizer.zero_grad()
        loss(states)["loss_diversity"].backward()
        optimizer.step()
    assert gap() > 20 * before, (before, gap())
    assert loss(states)["log_det"].item() > log_det_before + 5


def test_bad_input_fails_early():
    with pytest.raises(ValueError, match="actor"):
        DvDLoss(make_net())
    policies = linear_policies([0.0, 1.0])
    with pytest.raises(ValueError, match="coef"):
        DvDLoss(policies, coef=-0.1)
    with pytest.raises(ValueError, match="num_states"):
        DvDLoss(policies, num_states=0)
    loss = DvDLoss(policies, num_states=20)
    with pytest.raises(ValueError, match="num_states=20"):
        loss(TensorDict(observation=torch.zeros(5, 1), batch_size=[5]))
    with pytest.raises(ValueError, match="observation"):
        loss(TensorDict(other=torch.zeros(50, 1), batch_size=[50]))
    with pytest.raises(ValueError, match="embeddings"):
        dvd_kernel(torch.zeros(3))


# --- with PopulationPPO ------------------------------------------------------------------------
def dvd_ppo(seed: int, coef: float | None, **kwargs) -> tuple[PopulationPPO, DvDLoss | None]:
    actor, critic = make_agents(seed=seed)
    dvd = None if coef is None else DvDLoss(actor, coef=coef, generator=torch.Generator().manual_seed(1))
    ppo = PopulationPPO(actor, critic, generator=torch.Generator().manual_seed(0), extra_loss=dvd, **kwargs)
    return ppo, dvd


def test_a_zero_weight_leaves_the_update_unchanged_and_the_term_is_reported(batch):
    results = []
    for coef in (None, 0.0):
        ppo, _ = dvd_ppo(2, coef, num_epochs=2, minibatch_size=32)
        stats = ppo.update(batch.clone())
        results.append((ppo.actor_population.params.data.clone(), stats))
    torch.testing.assert_close(results[0][0], results[1][0])
    assert "loss_diversity" in results[1][1].keys() and results[1][1]["loss_diversity"].shape == (N,)
    assert "loss_diversity" not in results[0][1].keys()


def test_agents_are_coupled_only_through_the_diversity_term(batch):
    """One gradient step: agent 0 ignores agent 1's data, but not agent 1's parameters (through DvD only)."""
    kwargs = {"num_epochs": 1, "minibatch_size": E * T}  # a single minibatch step

    def agent0_after(data, coef, perturb_agent1=False):
        ppo, _ = dvd_ppo(3, coef, **kwargs)
        if perturb_agent1:
            with torch.no_grad():
                for value in ppo.actor_population.params.values(True, True):
                    value[1].add_(0.5 * torch.randn_like(value[1]))
        ppo.update(data.clone())
        return ppo.actor_population.params.data[0].clone(), ppo.actor_population.params.data[1].clone()

    changed = batch.clone()
    changed["next", "reward"][1] = changed["next", "reward"][1] * -3.0 + 1.0
    for coef in (None, 0.5):  # agent 1's rewards never reach agent 0
        (a0, a1), (b0, b1) = agent0_after(batch, coef), agent0_after(changed, coef)
        torch.testing.assert_close(a0, b0, rtol=0, atol=0)
        assert (a1 != b1).any()
    torch.manual_seed(5)
    base = agent0_after(batch, 0.5)[0]
    torch.manual_seed(5)
    moved = agent0_after(batch, 0.5, perturb_agent1=True)[0]
    assert (base != moved).any()  # with DvD, agent 1's parameters move agent 0
    torch.manual_seed(5)
    base = agent0_after(batch, None)[0]
    torch.manual_seed(5)
    moved = agent0_after(batch, None, perturb_agent1=True)[0]
    torch.testing.assert_close(base, moved, rtol=0, atol=0)  # without it, they do not


def test_dvd_update_spreads_the_population_and_reports_its_diagnostics(batch):
    states = TensorDict(observation=batch["observation"].reshape(-1, 6)[::7][:20].clone(), batch_size=[20])
    log_dets = {}
    for coef in (0.0, 0.5):
        ppo, dvd = dvd_ppo(4, coef, num_epochs=2, minibatch_size=32, lr=1e-3)
        stats = ppo.update(batch.clone())
        with torch.no_grad():
            log_dets[coef] = dvd_log_det(dvd.embeddings(states)).item()
        assert {"loss_diversity", "log_det", "kernel_mean"} <= set(stats.keys())
        assert torch.isfinite(stats["log_det"]).all()
    assert log_dets[0.5] > log_dets[0.0] + 0.8, log_dets  # measured: -4.5 vs -5.7


def test_checkpoint_with_the_diversity_term_resumes_identically(batch):
    ppo, _ = dvd_ppo(6, 0.1, num_epochs=1, minibatch_size=64)
    ppo.update(batch.clone())
    checkpoint = copy.deepcopy({"ppo": ppo.state_dict(), "optimizer": ppo.optimizer.state_dict()})
    resumed, _ = dvd_ppo(7, 0.1, num_epochs=1, minibatch_size=64)
    resumed.load_state_dict(checkpoint["ppo"])
    resumed.optimizer.load_state_dict(checkpoint["optimizer"])
    for model in (ppo, resumed):
        model.generator = torch.Generator().manual_seed(0)
        model.extra_loss.generator = torch.Generator().manual_seed(1)
        model.update(batch.clone())
    torch.testing.assert_close(resumed.actor_population.params.data, ppo.actor_population.params.data)
