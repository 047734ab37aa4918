"""TrajectoryEncoder, TrajectoryDecoder and TrajectoryVAE: shapes and keys in every layout, teacher
forcing, bad input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse import _keys
from torchrl_htse._validation import NonFiniteError
from torchrl_htse.modules import TrajectoryDecoder, TrajectoryEncoder, TrajectoryVAE

OBS_DIM, Z_DIM, HIDDEN = 6, 8, 16


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _trajectories(*batch: int, steps: int = 11, time_in_batch: bool = True) -> TensorDict:
    observation = torch.randn(*batch, steps, OBS_DIM)
    batch_size = [*batch, steps] if time_in_batch else list(batch)
    return TensorDict({_keys.OBSERVATION: observation}, batch_size=batch_size)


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


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_observations_are_refused_instead_of_giving_nan(bad):
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=HIDDEN)
    td = _trajectories(4)
    td[_keys.OBSERVATION][2, 5, 1] = bad
    with pytest.raises(NonFiniteError, match=r"observation holds NaN or inf \(1 of 264 entries\)"):
        vae(td)
    with pytest.raises(NonFiniteError, match="observation holds NaN or inf"):
        vae.embed(td)
    decoder = vae.decoder
    z, s0 = torch.randn(4, Z_DIM), torch.randn(4, OBS_DIM)
    with pytest.raises(NonFiniteError, match="z holds NaN or inf"):
        decoder.rollout(z.index_fill(0, torch.tensor([1]), bad), s0, 5)
    with pytest.raises(NonFiniteError, match="initial_observation holds NaN or inf"):
        decoder.rollout(z, s0.index_fill(0, torch.tensor([1]), bad), 5)


def test_integer_observations_are_refused_naming_the_argument():
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=HIDDEN)
    td = TensorDict(observation=torch.ones(2, 5, OBS_DIM, dtype=torch.long), batch_size=[2, 5])
    with pytest.raises(ValueError, match=r"observation must be a floating-point tensor .* torch\.int64"):
        vae(td)
    with pytest.raises(ValueError, match="initial_observation must be a floating-point tensor"):
        vae.decoder.rollout(torch.randn(2, Z_DIM), torch.ones(2, OBS_DIM, dtype=torch.long), 3)
    with pytest.raises(TypeError, match=r"z must be a torch\.Tensor, got list"):
        vae.decoder.rollout([0.0] * Z_DIM, torch.randn(OBS_DIM), 3)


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
