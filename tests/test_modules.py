"""Trajectory encoder / decoder / VAE and the z-conditioned actor."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor

from torchrl_htse import _keys
from torchrl_htse.modules import TrajectoryDecoder, TrajectoryEncoder, TrajectoryVAE, ZConditionedActor

OBS_DIM, Z_DIM, HIDDEN = 6, 8, 16


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _trajectories(*batch: int, steps: int = 11, time_in_batch: bool = True) -> TensorDict:
    observation = torch.randn(*batch, steps, OBS_DIM)
    batch_size = [*batch, steps] if time_in_batch else list(batch)
    return TensorDict({_keys.OBSERVATION: observation}, batch_size=batch_size)


# --------------------------------------------------------------------------- encoder


@pytest.mark.parametrize("batch", [(4,), (2, 3)])
@pytest.mark.parametrize("time_in_batch", [True, False])
def test_encoder_shapes_and_keys(batch, time_in_batch):
    encoder = TrajectoryEncoder(OBS_DIM, hidden_size=HIDDEN)
    td = _trajectories(*batch, time_in_batch=time_in_batch)
    out = encoder(td)
    assert out is td
    expected = (*batch, 11, Z_DIM) if time_in_batch else (*batch, Z_DIM)
    assert td[_keys.Z_LOC].shape == expected
    assert td[_keys.Z_SCALE].shape == expected
    assert (td[_keys.Z_SCALE] > 0).all()
    assert encoder.in_keys == [_keys.OBSERVATION]
    assert encoder.out_keys == [_keys.Z_LOC, _keys.Z_SCALE]
    if time_in_batch:  # one code per trajectory, broadcast along time
        assert (td[_keys.Z_LOC] == td[_keys.Z_LOC][..., :1, :]).all()


def test_encoder_is_one_code_per_trajectory_and_independent_across_batch():
    encoder = TrajectoryEncoder(OBS_DIM, hidden_size=HIDDEN)
    observation = torch.randn(5, 11, OBS_DIM)
    loc, scale = encoder.encode(observation)
    loc_single, scale_single = encoder.encode(observation[2:3])
    torch.testing.assert_close(loc[2:3], loc_single)
    torch.testing.assert_close(scale[2:3], scale_single)


def test_encoder_reads_both_ends_of_the_trajectory():
    encoder = TrajectoryEncoder(OBS_DIM, hidden_size=HIDDEN)
    observation = torch.randn(1, 11, OBS_DIM)
    base = encoder.encode(observation)[0]
    for t in (0, 5, 10):
        changed = observation.clone()
        changed[:, t] += 1.0
        assert not torch.allclose(encoder.encode(changed)[0], base)


def test_encoder_configurable_keys():
    encoder = TrajectoryEncoder(
        OBS_DIM,
        hidden_size=HIDDEN,
        observation_key=("traj", "obs"),
        z_loc_key=("latent", "mu"),
        z_scale_key=("latent", "sigma"),
    )
    td = TensorDict({("traj", "obs"): torch.randn(3, 7, OBS_DIM)}, batch_size=[3, 7])
    encoder(td)
    assert td["latent", "mu"].shape == (3, 7, Z_DIM)
    assert td["latent", "sigma"].shape == (3, 7, Z_DIM)
    assert _keys.Z_LOC not in td.keys()


def test_encoder_bad_input():
    encoder = TrajectoryEncoder(OBS_DIM, hidden_size=HIDDEN)
    with pytest.raises(ValueError, match="observation"):
        encoder(TensorDict(observation=torch.randn(3, 7, OBS_DIM + 1), batch_size=[3, 7]))
    with pytest.raises(
        ValueError, match="observation"
    ):  # neither layout: [B, T, F, 1] in a [B, T] tensordict
        encoder(TensorDict(observation=torch.randn(3, 7, OBS_DIM, 1), batch_size=[3, 7]))
    with pytest.raises(ValueError, match="observation"):
        encoder.encode(torch.randn(7, OBS_DIM + 1))
    with pytest.raises(KeyError, match="observation"):
        encoder(TensorDict(obs=torch.randn(3, 7, OBS_DIM), batch_size=[3, 7]))
    for kwargs, name in [
        ({"z_dim": 0}, "z_dim"),
        ({"hidden_size": -1}, "hidden_size"),
        ({"num_layers": 1.5}, "num_layers"),
        ({"min_scale": 0.0}, "min_scale"),
    ]:
        with pytest.raises(ValueError, match=name):
            TrajectoryEncoder(OBS_DIM, **kwargs)
    with pytest.raises(ValueError, match="observation_dim"):
        TrajectoryEncoder(0)


# --------------------------------------------------------------------------- decoder


@pytest.mark.parametrize("time_in_batch", [True, False])
def test_decoder_shapes_and_first_state(time_in_batch):
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN)
    td = _trajectories(2, 3, time_in_batch=time_in_batch)
    z = torch.randn(2, 3, Z_DIM)
    td[_keys.Z] = z.unsqueeze(-2).expand(2, 3, 11, Z_DIM) if time_in_batch else z
    decoder(td)
    reconstruction = td[_keys.RECONSTRUCTION]
    assert reconstruction.shape == td[_keys.OBSERVATION].shape
    torch.testing.assert_close(reconstruction[..., 0, :], td[_keys.OBSERVATION][..., 0, :])
    torch.testing.assert_close(
        reconstruction[..., 1:, :], decoder.rollout(z, td[_keys.OBSERVATION][..., 0, :], steps=10)
    )


@pytest.mark.parametrize("steps", [1, 5, 50])
def test_decoder_rollout_length(steps):
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN)
    assert decoder.rollout(torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM), steps).shape == (4, steps, OBS_DIM)


def test_decoder_autoregressive_rollout_ignores_targets_and_is_prefix_consistent():
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN)
    z, s0, targets = torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM), torch.randn(4, 10, OBS_DIM)
    free = decoder.rollout(z, s0, 10)
    torch.testing.assert_close(decoder.rollout(z, s0, 10, targets=targets, teacher_forcing=0.0), free)
    torch.testing.assert_close(decoder.rollout(z, s0, 4), free[:, :4])


def test_decoder_teacher_forcing_feeds_the_true_states():
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN)
    z, s0 = torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM)
    free = decoder.rollout(z, s0, 10)
    # Fed its own predictions as "true" states, teacher forcing reproduces the free rollout exactly.
    torch.testing.assert_close(decoder.rollout(z, s0, 10, targets=free, teacher_forcing=1.0), free)
    # Changing the true state s_k changes predictions from s_{k+1} on, and only those.
    targets = torch.randn(4, 10, OBS_DIM)
    forced = decoder.rollout(z, s0, 10, targets=targets, teacher_forcing=1.0)
    changed = targets.clone()
    changed[:, 4] += 1.0  # s_5
    forced_changed = decoder.rollout(z, s0, 10, targets=changed, teacher_forcing=1.0)
    torch.testing.assert_close(forced_changed[:, :5], forced[:, :5])
    assert not torch.allclose(forced_changed[:, 5], forced[:, 5])
    # The last true state s_T is never an input.
    last = targets.clone()
    last[:, -1] += 1.0
    torch.testing.assert_close(decoder.rollout(z, s0, 10, targets=last, teacher_forcing=1.0), forced)
    # A partial ratio mixes both.
    torch.manual_seed(1)
    mixed = decoder.rollout(z, s0, 10, targets=targets, teacher_forcing=0.5)
    assert not torch.allclose(mixed, forced)
    assert not torch.allclose(mixed, free)


def test_decoder_teacher_forcing_in_tensordict_forward():
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN, teacher_forcing=1.0)
    td = _trajectories(3, time_in_batch=False)
    td[_keys.Z] = torch.randn(3, Z_DIM)
    observation = td[_keys.OBSERVATION]
    expected = decoder.rollout(td[_keys.Z], observation[:, 0], 10, targets=observation[:, 1:])
    torch.testing.assert_close(decoder(td)[_keys.RECONSTRUCTION][:, 1:], expected)
    decoder.teacher_forcing = 0.0
    expected = decoder.rollout(td[_keys.Z], observation[:, 0], 10)
    torch.testing.assert_close(decoder(td)[_keys.RECONSTRUCTION][:, 1:], expected)


def test_decoder_predict_delta_off():
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN, predict_delta=False)
    z, s0 = torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM)
    out = decoder.rollout(z, s0, 1)
    state = decoder.cell(torch.cat([z, s0], -1))
    torch.testing.assert_close(out[:, 0], decoder.head(state[0]))


def test_decoder_configurable_keys():
    decoder = TrajectoryDecoder(
        OBS_DIM, hidden_size=HIDDEN, observation_key="obs", z_key=("latent", "code"), reconstruction_key="rec"
    )
    td = TensorDict(
        {"obs": torch.randn(3, 7, OBS_DIM), ("latent", "code"): torch.randn(3, Z_DIM)}, batch_size=[3]
    )
    assert decoder(td)["rec"].shape == (3, 7, OBS_DIM)
    assert decoder.in_keys == ["obs", ("latent", "code")]
    assert decoder.out_keys == ["rec"]


def test_decoder_bad_input():
    decoder = TrajectoryDecoder(OBS_DIM, hidden_size=HIDDEN)
    z, s0 = torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM)
    with pytest.raises(ValueError, match="targets must be given"):
        decoder.rollout(z, s0, 5, teacher_forcing=1.0)
    with pytest.raises(ValueError, match="targets"):
        decoder.rollout(z, s0, 5, targets=torch.randn(4, 6, OBS_DIM), teacher_forcing=1.0)
    with pytest.raises(ValueError, match="initial_observation"):
        decoder.rollout(z, torch.randn(3, OBS_DIM), 5)
    with pytest.raises(ValueError, match="z must"):
        decoder.rollout(torch.randn(4, Z_DIM + 1), s0, 5)
    with pytest.raises(ValueError, match="steps"):
        decoder.rollout(z, s0, 0)
    with pytest.raises(ValueError, match="teacher_forcing"):
        decoder.teacher_forcing = 1.5
    with pytest.raises(ValueError, match="teacher_forcing"):
        TrajectoryDecoder(OBS_DIM, teacher_forcing=-0.1)
    with pytest.raises(ValueError, match="time steps"):  # s_0 alone: nothing to decode
        decoder(TensorDict(observation=torch.randn(3, 1, OBS_DIM), z=torch.randn(3, Z_DIM), batch_size=[3]))


# --------------------------------------------------------------------------- VAE


def test_vae_forward_keys_and_sampling():
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=HIDDEN)
    td = _trajectories(4)
    vae(td)
    for key in (_keys.Z_LOC, _keys.Z_SCALE, _keys.Z, _keys.RECONSTRUCTION):
        assert key in td.keys()
    assert td[_keys.Z].shape == (4, 11, Z_DIM)
    assert td[_keys.RECONSTRUCTION].shape == (4, 11, OBS_DIM)
    assert not torch.allclose(td[_keys.Z], td[_keys.Z_LOC])  # a sample by default
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        vae(td)
    torch.testing.assert_close(td[_keys.Z], td[_keys.Z_LOC])
    assert vae.out_keys == [_keys.Z_LOC, _keys.Z_SCALE, _keys.Z, _keys.RECONSTRUCTION]


def test_vae_embed_is_the_encoder_mean_in_every_layout():
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=HIDDEN)
    td = _trajectories(2, 3)
    expected = vae.encoder.encode(td[_keys.OBSERVATION])[0]
    assert expected.shape == (2, 3, Z_DIM)
    torch.testing.assert_close(vae.embed(td), expected)
    torch.testing.assert_close(vae.embed(td[_keys.OBSERVATION]), expected)
    inner = TensorDict({_keys.OBSERVATION: td[_keys.OBSERVATION]}, batch_size=[2, 3])  # time inside entries
    torch.testing.assert_close(vae.embed(inner), expected)


def test_vae_configurable_keys():
    vae = TrajectoryVAE.from_dims(
        OBS_DIM,
        hidden_size=HIDDEN,
        observation_key="obs",
        z_loc_key="mu",
        z_scale_key="sigma",
        z_key="code",
        reconstruction_key="rec",
    )
    td = TensorDict(obs=torch.randn(3, 7, OBS_DIM), batch_size=[3, 7])
    vae(td)
    assert set(td.keys()) == {"obs", "mu", "sigma", "code", "rec"}
    assert vae.embed(td).shape == (3, Z_DIM)


def test_vae_rejects_mismatched_parts():
    encoder = TrajectoryEncoder(OBS_DIM, hidden_size=HIDDEN)
    with pytest.raises(ValueError, match="z_dim"):
        TrajectoryVAE(encoder, TrajectoryDecoder(OBS_DIM, z_dim=4))
    with pytest.raises(ValueError, match="observation_dim"):
        TrajectoryVAE(encoder, TrajectoryDecoder(OBS_DIM + 1))
    with pytest.raises(ValueError, match="observation_key"):
        TrajectoryVAE(encoder, TrajectoryDecoder(OBS_DIM, observation_key="obs"))
    with pytest.raises(TypeError, match="decoder"):
        TrajectoryVAE(encoder, encoder)


# --------------------------------------------------------------------------- z-conditioned actor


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


def test_capped_scale_stays_below_its_ceiling_with_a_gradient_everywhere():
    from torchrl_htse.experiment import PopulationConfig
    from torchrl_htse.htse import HTSEConfig
    from torchrl_htse.modules import CappedNormalParamExtractor

    raw = torch.linspace(-5, 10, 200).unsqueeze(-1).repeat(1, 2).requires_grad_()
    _, scale = CappedNormalParamExtractor(1.5)(torch.cat([torch.zeros_like(raw), raw], -1))
    assert (scale < 1.5).all() and (scale > 0).all()  # a raw scale of 10 is 7 times the ceiling
    assert (scale[1:] >= scale[:-1]).all(), "increasing in the raw output"
    scale.sum().backward()
    assert (raw.grad > 0).all(), "no frozen agents at the ceiling"
    # a clone starts at its exploration scale below the ceiling, in the stacked population too
    agent = ZConditionedActor(6, 2, max_scale=1.5).clone_with_fixed_z(torch.zeros(8), exploration_scale=1.0)
    out = agent(TensorDict(observation=torch.randn(4, 6), batch_size=[4]))
    torch.testing.assert_close(out["scale"], torch.ones(4, 2))
    with pytest.raises(ValueError, match="max_scale"):
        CappedNormalParamExtractor(0.0)
    with pytest.raises(ValueError, match="exploration_scale must be < the policy's max_scale"):
        ZConditionedActor(6, 2, max_scale=1.0).clone_with_fixed_z(torch.zeros(8), exploration_scale=1.0)
    with pytest.raises(ValueError, match="max_action_scale"):
        PopulationConfig(max_action_scale=-1.0).validate()
    with pytest.raises(ValueError, match="exploration_scale must be < max_action_scale"):
        HTSEConfig(max_action_scale=1.0, exploration_scale=1.0).validate()
