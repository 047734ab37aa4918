"""ZConditionedActor and its fixed-z clones: bounds and log-probs, clones equal to the conditioned actor,
stacked in one vmapped call, exploration scale."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor

from torchrl_htse import _keys
from torchrl_htse._validation import NonFiniteError
from torchrl_htse.modules import ZConditionedActor

OBS_DIM, Z_DIM = 6, 8


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _deterministic(module, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return module(td)


def test_actor_shapes_bounds_and_log_prob():
    actor = ZConditionedActor(OBS_DIM, 2, return_log_prob=True)
    td = TensorDict(observation=torch.randn(5, 7, OBS_DIM), z=torch.randn(5, 7, Z_DIM), batch_size=[5, 7])
    with set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    assert td["action"].shape == (5, 7, 2)
    assert td[_keys.ACTION_LOG_PROB].shape == (5, 7)
    assert (td["action"].abs() <= 1).all()
    assert actor.in_keys == [_keys.OBSERVATION, _keys.Z]
    # z changes the action
    other = td.clone()
    other[_keys.Z] = torch.randn(5, 7, Z_DIM)
    assert not torch.allclose(_deterministic(actor, td)["action"], _deterministic(actor, other)["action"])


def test_actor_configurable_keys_and_bounds():
    actor = ZConditionedActor(
        3, 1, z_dim=4, low=-2.0, high=2.0, observation_key="state", z_key=("agent", "z"), action_key="act"
    )
    td = TensorDict({"state": torch.randn(10, 3), ("agent", "z"): torch.randn(10, 4)}, batch_size=[10])
    with set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    assert td["act"].shape == (10, 1)
    assert (td["act"].abs() <= 2).all()
    agent = actor.clone_with_fixed_z(torch.randn(4))
    assert agent.in_keys == ["state"]
    assert _deterministic(agent, TensorDict(state=torch.randn(10, 3), batch_size=[10]))["act"].shape == (
        10,
        1,
    )


def test_actor_bad_input():
    with pytest.raises(ValueError, match="low must be < high"):
        ZConditionedActor(OBS_DIM, 2, low=1.0, high=-1.0)
    with pytest.raises(ValueError, match="num_cells"):
        ZConditionedActor(OBS_DIM, 2, num_cells=64)
    with pytest.raises(ValueError, match="action_dim"):
        ZConditionedActor(OBS_DIM, 0)
    actor = ZConditionedActor(OBS_DIM, 2)
    with pytest.raises(ValueError, match="z must have shape"):
        actor.clone_with_fixed_z(torch.randn(2, Z_DIM))


@pytest.mark.parametrize("key", ["observation", "z"])
def test_actor_refuses_nan_inputs_instead_of_acting_on_them(key):
    actor = ZConditionedActor(OBS_DIM, 2)
    td = TensorDict(observation=torch.randn(5, OBS_DIM), z=torch.randn(5, Z_DIM), batch_size=[5])
    td[key][3, 0] = float("nan")
    with pytest.raises(NonFiniteError, match=rf"^{key} holds NaN or inf \(1 of"):
        actor(td)


def test_actor_refuses_integer_observations_naming_them():
    actor = ZConditionedActor(OBS_DIM, 2)
    td = TensorDict(
        observation=torch.ones(5, OBS_DIM, dtype=torch.int32), z=torch.randn(5, Z_DIM), batch_size=[5]
    )
    with pytest.raises(ValueError, match=r"observation must be a floating-point tensor .* torch\.int32"):
        actor(td)


def test_clone_with_fixed_z_matches_the_conditioned_actor_and_is_independent():
    actor = ZConditionedActor(OBS_DIM, 2, return_log_prob=True)
    z = torch.randn(Z_DIM)
    agent = actor.clone_with_fixed_z(z)
    assert isinstance(agent, ProbabilisticActor) and not isinstance(agent, ZConditionedActor)
    observation = torch.randn(9, OBS_DIM)
    expected = _deterministic(
        actor, TensorDict(observation=observation, z=z.expand(9, Z_DIM), batch_size=[9])
    )["action"]
    got = _deterministic(agent, TensorDict(observation=observation, batch_size=[9]))["action"]
    torch.testing.assert_close(got, expected)
    # z is a buffer, not trained by an optimiser over parameters()
    names = [name for name, _ in agent.named_parameters()]
    assert not any(name.endswith(".z") for name in names)
    assert any(name.endswith(".z") for name, _ in agent.named_buffers())
    # The clone owns its weights and its z.
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)
        z.add_(1.0)
    torch.testing.assert_close(
        _deterministic(agent, TensorDict(observation=observation, batch_size=[9]))["action"], got
    )
    # PPO-ready: it writes a log-prob when sampling
    with set_exploration_type(ExplorationType.RANDOM):
        td = agent(TensorDict(observation=observation, batch_size=[9]))
    assert td[_keys.ACTION_LOG_PROB].shape == (9,)


def _population_network_call(networks):
    """Stacks per-agent (loc, scale) networks and returns a function calling all of them in one vmap (ex04)."""
    params = TensorDict.from_modules(*networks, as_module=True)
    skeleton = copy.deepcopy(networks[0])

    def call_one(p, td):
        with p.to_module(skeleton):
            return skeleton(td)

    return params, torch.vmap(call_one, (0, 0))


def test_fixed_z_clones_stack_and_run_in_one_vmapped_call():
    actor = ZConditionedActor(OBS_DIM, 2)
    zs = torch.randn(3, Z_DIM)
    agents = [actor.clone_with_fixed_z(z) for z in zs]
    with torch.no_grad():  # agents drift apart during RL training
        for i, agent in enumerate(agents[1:], start=1):
            for p in agent.parameters():
                p.add_(0.1 * i * torch.randn_like(p))
    networks = [agent.module[0] for agent in agents]
    params, population = _population_network_call(networks)
    assert params.batch_size == (3,)
    torch.testing.assert_close(params["module", "z"], zs)  # each member carries its z

    observation = torch.randn(3, 5, OBS_DIM)  # [agents, envs per agent, obs]
    out = population(params, TensorDict(observation=observation, batch_size=[3, 5]))
    assert out["loc"].shape == (3, 5, 2)
    for i, network in enumerate(networks):
        ref = network(TensorDict(observation=observation[i], batch_size=[5]))
        torch.testing.assert_close(out["loc"][i], ref["loc"])
        torch.testing.assert_close(out["scale"][i], ref["scale"])

    # Sampling outside the vmap (stack-notes): the deterministic actions match the per-agent actors'.
    dist = agents[0].module[1].get_dist(out)  # the distribution module (no weights) is shared
    for i, agent in enumerate(agents):
        ref = _deterministic(agent, TensorDict(observation=observation[i], batch_size=[5]))
        torch.testing.assert_close(dist.deterministic_sample[i], ref["action"])

    # Gradients reach each member's slice of the stacked weights, and not the buffers.
    out["loc"][1].sum().backward()
    grads = [p.grad for p in params.values(True, True) if isinstance(p, torch.nn.Parameter)]
    assert grads and all(g is not None for g in grads)
    assert all(g[1].abs().sum() > 0 and g[0].abs().sum() == 0 and g[2].abs().sum() == 0 for g in grads)


def test_fixed_z_clones_drive_a_population_actor():
    from torchrl_htse.modules import make_population_actor

    actor = ZConditionedActor(OBS_DIM, 2, return_log_prob=True)
    zs = torch.randn(3, Z_DIM)
    agents = [actor.clone_with_fixed_z(z) for z in zs]
    population = make_population_actor([agent.module[0] for agent in agents], agents[0].spec["action"])
    observation = torch.randn(3, 4, OBS_DIM)
    out = _deterministic(population, TensorDict(observation=observation, batch_size=[3, 4]))
    for i, agent in enumerate(agents):
        ref = _deterministic(agent, TensorDict(observation=observation[i], batch_size=[4]))
        torch.testing.assert_close(out["action"][i], ref["action"])
    with set_exploration_type(ExplorationType.RANDOM):
        sampled = population(TensorDict(observation=observation, batch_size=[3, 4]))
    assert sampled[_keys.ACTION_LOG_PROB].shape == (3, 4)


def test_fixed_z_clone_with_exploration_scale_keeps_the_mean_and_sets_a_constant_scale():
    actor = ZConditionedActor(observation_dim=6, action_dim=2)
    z = torch.randn(8)
    plain = actor.clone_with_fixed_z(z)
    quiet = actor.clone_with_fixed_z(z, exploration_scale=0.3)
    td = TensorDict(observation=torch.randn(50, 6), batch_size=[50])
    a, b = plain.module[0](td.clone()), quiet.module[0](td.clone())
    torch.testing.assert_close(a["loc"], b["loc"])
    torch.testing.assert_close(b["scale"], torch.full_like(b["scale"], 0.3), atol=1e-4, rtol=1e-4)
    assert any(p.requires_grad for p in quiet.parameters()), "the scale stays trainable"
    with pytest.raises(ValueError, match="exploration_scale"):
        actor.clone_with_fixed_z(z, exploration_scale=0.0)


def test_z_actor_names_which_input_has_the_wrong_size():
    actor = ZConditionedActor(6, 2, z_dim=8)
    with pytest.raises(ValueError, match="observation must have 6 features"):
        actor(TensorDict(observation=torch.zeros(3, 5), z=torch.zeros(3, 8), batch_size=[3]))
    with pytest.raises(ValueError, match="z must have 8 entries"):
        actor(TensorDict(observation=torch.zeros(3, 6), z=torch.zeros(3, 7), batch_size=[3]))
