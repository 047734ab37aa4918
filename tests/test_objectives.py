"""Trajectory distance, contrastive / BC / ELBO terms, TrajectoryEmbeddingLoss, and a short fit."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse import _keys
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import (
    TrajectoryEmbeddingLoss,
    _functional,
    behavior_cloning_loss,
    gaussian_reconstruction_loss,
    kl_to_standard_normal,
    trajectory_contrastive_loss,
    trajectory_distance,
)

# pytest-xdist (make test): the fitted model is computed once, on one worker
pytestmark = pytest.mark.xdist_group("objectives")

OBS_DIM, ACT_DIM, Z_DIM = 6, 2, 8


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# --------------------------------------------------------------------------- trajectory distance


def test_trajectory_distance_hand_computed():
    a = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    b = torch.tensor([[3.0, 4.0], [1.0, 1.0], [2.0, -2.0]])
    assert trajectory_distance(a, b).item() == pytest.approx(5.0 + 0.0 + 2.0)
    assert trajectory_distance(b, a).item() == pytest.approx(7.0)
    assert trajectory_distance(a, a).item() == 0.0


def test_trajectory_distance_broadcasts_leading_dimensions():
    a, b = torch.randn(4, 1, 9, 2), torch.randn(1, 3, 9, 2)
    d = trajectory_distance(a, b)
    assert d.shape == (4, 3)
    assert d[2, 1].item() == pytest.approx(trajectory_distance(a[2, 0], b[0, 1]).item(), rel=1e-5)


def test_trajectory_distance_pairwise_matches_broadcasting(monkeypatch):
    a, b = torch.randn(5, 13, 2), torch.randn(7, 13, 2)
    expected = trajectory_distance(a[:, None], b[None])
    pairwise = trajectory_distance(a, b, pairwise=True)
    assert pairwise.shape == (5, 7)
    torch.testing.assert_close(pairwise, expected)
    # Chunked over time when N * M * T is large: same values.
    monkeypatch.setattr(_functional, "_PAIRWISE_CHUNK_ELEMENTS", 5 * 7 * 3)
    torch.testing.assert_close(trajectory_distance(a, b, pairwise=True), expected)
    # Within one batch: symmetric with an exactly zero diagonal.
    d = trajectory_distance(a, a, pairwise=True)
    torch.testing.assert_close(d, d.T)
    assert (d.diagonal() == 0).all()


def test_trajectory_distance_bad_input():
    with pytest.raises(ValueError, match="b has T=5 time steps but a has T=4"):
        trajectory_distance(torch.randn(4, 2), torch.randn(5, 2))
    with pytest.raises(ValueError, match="b has P=3"):
        trajectory_distance(torch.randn(4, 2), torch.randn(4, 3))
    with pytest.raises(ValueError, match="a must have shape"):
        trajectory_distance(torch.randn(4), torch.randn(4, 2))
    with pytest.raises(ValueError, match="pairwise=True, a"):
        trajectory_distance(torch.randn(2, 3, 4, 2), torch.randn(3, 4, 2), pairwise=True)
    with pytest.raises(ValueError, match="T=4"):
        trajectory_distance(torch.randn(3, 4, 2), torch.randn(3, 5, 2), pairwise=True)
    with pytest.raises(TypeError, match=r"b must be a torch\.Tensor"):
        trajectory_distance(torch.randn(4, 2), [[0.0, 0.0]] * 4)


# --------------------------------------------------------------------------- contrastive term, Eq. (2)


def _reference_contrastive(embeddings, distances, temperature):
    """Eq. (2) written out with Python loops, straight from the paper's description."""
    batch = len(embeddings)
    total = 0.0
    for i in range(batch):
        others = sorted((j for j in range(batch) if j != i), key=lambda j: (distances[i, j].item(), j))
        positive, negatives = others[0], others[len(others) - len(others) // 2 :]

        def sim(u, v):
            return (embeddings[u] @ embeddings[v] / (embeddings[u].norm() * embeddings[v].norm())).item()

        numerator = math.exp(sim(i, positive) / temperature)
        denominator = numerator + sum(math.exp(sim(i, n) / temperature) for n in negatives)
        total += -math.log(numerator / denominator)
    return total / batch


def test_contrastive_hand_computed_three_trajectories():
    # Anchor 0: positive 1 (d=1), negative 2 (d=3). Anchor 1: positive 0, negative 2. Anchor 2: positive 1,
    # negative 0. Cosine similarities: s01 = 0, s02 = -1, s12 = 0.
    z = torch.tensor([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]])
    d = torch.tensor([[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]])
    tau = 0.5
    per_anchor = [
        math.log(1 + math.exp(-1 / tau)),  # -log(e^0 / (e^0 + e^{-1/tau}))
        math.log(2.0),  # -log(e^0 / (e^0 + e^0))
        math.log(1 + math.exp(-1 / tau)),
    ]
    expected = sum(per_anchor) / 3
    assert trajectory_contrastive_loss(z, d, temperature=tau).item() == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("batch", [3, 4, 7, 16])
def test_contrastive_matches_the_written_out_equation(batch):
    z = torch.randn(batch, Z_DIM)
    positions = torch.randn(batch, 10, 2)
    d = trajectory_distance(positions, positions, pairwise=True)
    for tau in (0.07, 1.0):
        got = trajectory_contrastive_loss(z, d, temperature=tau).item()
        assert got == pytest.approx(_reference_contrastive(z, d, tau), rel=1e-5)


def test_contrastive_ties_broken_by_batch_order():
    z = torch.randn(5, Z_DIM)
    d = torch.ones(5, 5)  # every trajectory equally far: positive = first other, negatives = last two
    assert trajectory_contrastive_loss(z, d).item() == pytest.approx(
        _reference_contrastive(z, d, 0.07), rel=1e-5
    )


def test_contrastive_identified_positive_beats_shuffled_assignment():
    # Two families far apart in trajectory space; embeddings that follow the families vs shuffled ones.
    family = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    positions = torch.randn(8, 10, 2) * 0.1 + (family.float() * 2 - 1)[:, None, None] * torch.tensor(
        [0.0, 5.0]
    )
    d = trajectory_distance(positions, positions, pairwise=True)
    aligned = torch.randn(8, Z_DIM) * 0.1 + (family.float() * 2 - 1)[:, None]
    shuffled = aligned[torch.tensor([0, 4, 1, 5, 2, 6, 3, 7])]
    assert trajectory_contrastive_loss(aligned, d) < 0.05
    assert trajectory_contrastive_loss(shuffled, d) > 1.0


def test_contrastive_temperature_divides_the_similarity():
    # With the positive identical and the negatives opposite, a temperature of 0.07 drives the loss to ~0;
    # the paper's literal "0.07 * sim" would leave it near log(1 + |T_n|) = log 2.
    z = torch.tensor([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    d = torch.tensor([[0.0, 1.0, 9.0], [1.0, 0.0, 2.0], [9.0, 2.0, 0.0]])
    loss_anchor_0_and_1 = math.log(1 + math.exp(-2 / 0.07))
    value = trajectory_contrastive_loss(z, d).item()
    # anchors 0 and 1: positive sim 1, negative sim -1; anchor 2: positive 1 (sim -1), negative 0 (sim -1).
    expected = (2 * loss_anchor_0_and_1 + math.log(2.0)) / 3
    assert value == pytest.approx(expected, rel=1e-6)
    assert 2 * loss_anchor_0_and_1 < 1e-10


def test_contrastive_gradient_reaches_embeddings_only():
    z = torch.randn(6, Z_DIM, requires_grad=True)
    d = torch.rand(6, 6, requires_grad=True)
    trajectory_contrastive_loss(z, d).backward()
    assert z.grad is not None and z.grad.abs().sum() > 0
    assert d.grad is None
    assert (d >= 0).all()  # the caller's distances are not modified (the diagonal is masked on a copy)


def test_contrastive_bad_input():
    with pytest.raises(ValueError, match="embeddings must hold at least 3 trajectories"):
        trajectory_contrastive_loss(torch.randn(2, Z_DIM), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="distances must have shape"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.zeros(4, 3))
    with pytest.raises(ValueError, match="embeddings must have shape"):
        trajectory_contrastive_loss(torch.randn(4), torch.zeros(4, 4))
    with pytest.raises(ValueError, match="temperature"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.zeros(4, 4), temperature=0.0)
    with pytest.raises(ValueError, match="NaN"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.full((4, 4), float("nan")))


# --------------------------------------------------------------------------- BC, Eq. (3), and the ELBO terms


def test_behavior_cloning_hand_computed():
    predicted = torch.tensor([[[0.5, -0.5], [1.0, 1.0]]])
    action = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    # pairs: 0.5 * (0.25 + 0.25) = 0.25 and 0.5 * 1 = 0.5; mean 0.375
    assert behavior_cloning_loss(predicted, action).item() == pytest.approx(0.375)
    with pytest.raises(ValueError, match="action must have the shape"):
        behavior_cloning_loss(predicted, action[..., :1])


def test_kl_to_standard_normal():
    assert (kl_to_standard_normal(torch.zeros(4, Z_DIM), torch.ones(4, Z_DIM)) == 0).all()
    loc, scale = torch.randn(4, Z_DIM), torch.rand(4, Z_DIM) + 0.1
    expected = torch.distributions.kl_divergence(
        torch.distributions.Normal(loc, scale), torch.distributions.Normal(0.0, 1.0)
    ).sum(-1)
    torch.testing.assert_close(kl_to_standard_normal(loc, scale), expected)
    with pytest.raises(ValueError, match="scale"):
        kl_to_standard_normal(loc, scale[:, :2])


def test_gaussian_reconstruction_loss():
    target = torch.randn(3, 5, 4)
    assert (gaussian_reconstruction_loss(target, target) == 0).all()
    torch.testing.assert_close(
        gaussian_reconstruction_loss(target + 2.0, target), torch.full((3,), 0.5 * 4.0 * 5 * 4)
    )
    with pytest.raises(ValueError, match="target"):
        gaussian_reconstruction_loss(target, target[:, :4])


# --------------------------------------------------------------------------- TrajectoryEmbeddingLoss


def _make_loss(**kwargs):
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=16)
    actor = ZConditionedActor(OBS_DIM, ACT_DIM, num_cells=(16,))
    return TrajectoryEmbeddingLoss(vae, actor, **kwargs)


def _batch(num: int = 8, steps: int = 11) -> TensorDict:
    return TensorDict(
        {
            _keys.OBSERVATION: torch.randn(num, steps, OBS_DIM),
            _keys.POSITION: torch.randn(num, steps, 2),
            _keys.ACTION: torch.rand(num, steps, ACT_DIM) * 2 - 1,
        },
        batch_size=[num, steps],
    )


LOSS_TERMS = ["loss_reconstruction", "loss_kl", "loss_contrastive", "loss_bc"]


def test_loss_outputs_and_keys():
    loss = _make_loss()
    out = loss(_batch())
    assert set(out.keys()) == set(loss.out_keys)
    assert all(out[k].shape == () and torch.isfinite(out[k]) for k in loss.out_keys)
    assert all(out[k].requires_grad for k in LOSS_TERMS)
    assert not out["kl"].requires_grad and not out["reconstruction_mse"].requires_grad
    assert loss.in_keys == [_keys.OBSERVATION, _keys.POSITION, _keys.ACTION]
    assert (loss.contrastive_coef, loss.temperature) == (2.0, 0.07)  # paper defaults
    torch.testing.assert_close(out["kl"], out["loss_kl"].detach())


def test_loss_set_keys():
    loss = _make_loss()
    loss.set_keys(observation=("traj", "obs"), position=("next", "position"), action="act")
    assert loss.in_keys == [("traj", "obs"), ("next", "position"), "act"]
    base = _batch()
    renamed = TensorDict(
        {
            ("traj", "obs"): base[_keys.OBSERVATION],
            ("next", "position"): base[_keys.POSITION],
            "act": base[_keys.ACTION],
        },
        batch_size=base.batch_size,
    )
    torch.manual_seed(1)
    got = loss(renamed)
    loss.set_keys(observation=None, position=None, action=None)  # back to the defaults
    assert loss.in_keys == [_keys.OBSERVATION, _keys.POSITION, _keys.ACTION]
    torch.manual_seed(1)
    expected = loss(base)
    for key in LOSS_TERMS:
        torch.testing.assert_close(got[key], expected[key])
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(velocity="v")


def test_loss_same_value_in_every_layout():
    loss = _make_loss()
    base = _batch(8)
    inner = TensorDict(base.to_dict(), batch_size=[8])  # time inside the entries
    nested = base.reshape(2, 4, 11)  # [N, E, T]: flattened into 8 trajectories
    values = []
    for td in (base, inner, nested):
        torch.manual_seed(3)
        values.append(loss(td))
    for out in values[1:]:
        for key in LOSS_TERMS:
            torch.testing.assert_close(out[key], values[0][key])


def test_loss_coefficients_scale_their_terms():
    base = _batch()
    torch.manual_seed(0)
    loss = _make_loss()
    torch.manual_seed(4)
    ref = loss(base)
    loss.reconstruction_coef, loss.kl_coef, loss.contrastive_coef, loss.bc_coef = 3.0, 0.5, 0.0, 2.0
    torch.manual_seed(4)
    out = loss(base)
    torch.testing.assert_close(out["loss_reconstruction"], 3.0 * ref["loss_reconstruction"])
    torch.testing.assert_close(out["loss_kl"], 0.5 * ref["loss_kl"])
    assert out["loss_contrastive"].item() == 0.0
    torch.testing.assert_close(out["loss_bc"], 2.0 * ref["loss_bc"])


def _parts_with_gradient(loss, term, batch):
    loss.zero_grad(set_to_none=True)
    loss(batch)[term].backward()
    parts = {"encoder": loss.vae.encoder, "decoder": loss.vae.decoder, "actor": loss.actor}
    return {
        name
        for name, module in parts.items()
        if any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    }


@pytest.mark.parametrize(
    ("term", "expected"),
    [
        ("loss_reconstruction", {"encoder", "decoder"}),
        ("loss_kl", {"encoder"}),
        ("loss_contrastive", {"encoder"}),
        ("loss_bc", {"actor", "encoder"}),
    ],
)
def test_loss_gradients_reach_the_right_parameters(term, expected):
    assert _parts_with_gradient(_make_loss(), term, _batch()) == expected


def test_loss_bc_can_be_kept_off_the_encoder():
    assert _parts_with_gradient(_make_loss(bc_through_encoder=False), "loss_bc", _batch()) == {"actor"}


def test_loss_uses_the_decoder_teacher_forcing_setting():
    loss = _make_loss()
    base = _batch()
    torch.manual_seed(5)
    free = loss(base)["loss_reconstruction"]
    loss.vae.decoder.teacher_forcing = 1.0
    torch.manual_seed(5)
    forced = loss(base)["loss_reconstruction"]
    assert not torch.allclose(free, forced)


def test_loss_bad_input():
    loss = _make_loss()
    base = _batch()
    with pytest.raises(ValueError, match="at least 3 trajectories"):
        loss(base[:2])
    mismatch = TensorDict(
        {_keys.OBSERVATION: base[_keys.OBSERVATION], _keys.ACTION: base[_keys.ACTION]}, batch_size=[8]
    )
    mismatch[_keys.POSITION] = torch.randn(8, 10, 2)  # T mismatch: 10 positions for 11 observations
    with pytest.raises(ValueError, match="position"):
        loss(mismatch)
    wrong_features = base.clone()
    wrong_features[_keys.OBSERVATION] = torch.randn(8, 11, OBS_DIM + 1)
    with pytest.raises(ValueError, match="observation"):
        loss(wrong_features)
    wrong_actions = base.clone()
    wrong_actions[_keys.ACTION] = torch.randn(8, 11, ACT_DIM + 1)
    with pytest.raises(ValueError, match="action"):
        loss(wrong_actions)
    with pytest.raises(KeyError, match="position"):
        loss(base.exclude(_keys.POSITION))


def test_loss_bad_construction():
    vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=16)
    with pytest.raises(ValueError, match="observation_dim"):
        TrajectoryEmbeddingLoss(vae, ZConditionedActor(OBS_DIM + 1, ACT_DIM))
    with pytest.raises(ValueError, match="z_dim"):
        TrajectoryEmbeddingLoss(vae, ZConditionedActor(OBS_DIM, ACT_DIM, z_dim=4))
    with pytest.raises(TypeError, match="actor"):
        TrajectoryEmbeddingLoss(vae, torch.nn.Linear(2, 2))
    actor = ZConditionedActor(OBS_DIM, ACT_DIM)
    for kwargs, name in [({"kl_coef": -1.0}, "kl_coef"), ({"temperature": 0.0}, "temperature")]:
        with pytest.raises(ValueError, match=name):
            TrajectoryEmbeddingLoss(vae, actor, **kwargs)


# --------------------------------------------------------------------------- a short fit

STEPS, DT = 31, 0.1
#: Per-feature scale of the synthetic observations (x, y, z, vx, vy, vz), as an ObservationNorm would set it.
OBS_SCALE = torch.tensor([0.6, 0.6, 1.0, 0.07, 0.07, 1.0])


def _observation(position: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    zeros = torch.zeros(*position.shape[:-1], 1)
    return torch.cat([position, zeros, velocity, zeros], -1) / OBS_SCALE


def two_route_trajectories(num: int, generator: torch.Generator) -> tuple[TensorDict, torch.Tensor]:
    """A point mass from (-1, 0) to (1, 0) around an obstacle at the origin: even rows above, odd rows below.

    A waypoint controller with noise steers it through ``(0, +-h)``, ``h`` in ``[0.6, 0.9]``, then to the goal;
    ``position += DT * action``. Observations mimic POINT's ``[x, y, z, vx, vy, vz]``, scaled to unit size.
    """
    route = torch.arange(num) % 2  # 1: above, 0: below
    side = route.float() * 2 - 1
    position = torch.stack(
        [-1 + 0.1 * torch.randn(num, generator=generator), 0.1 * torch.randn(num, generator=generator)], -1
    )
    waypoint = torch.stack([torch.zeros(num), side * (0.6 + 0.3 * torch.rand(num, generator=generator))], -1)
    goal = torch.tensor([1.0, 0.0]).expand(num, 2)
    velocity = torch.zeros(num, 2)
    passed = torch.zeros(num, 1, dtype=torch.bool)
    observations, positions, actions = [], [], []
    for _ in range(STEPS):
        target = torch.where(passed, goal, waypoint)
        action = (
            (3.0 * (target - position)).clamp(-1, 1) + 0.05 * torch.randn(num, 2, generator=generator)
        ).clamp(-1, 1)
        observations.append(_observation(position, velocity))
        positions.append(position)
        actions.append(action)
        velocity = DT * action
        position = position + velocity
        passed = passed | ((position - waypoint).norm(dim=-1, keepdim=True) < 0.2)
    td = TensorDict(
        {
            _keys.OBSERVATION: torch.stack(observations, 1),
            _keys.POSITION: torch.stack(positions, 1),
            _keys.ACTION: torch.stack(actions, 1),
        },
        batch_size=[num, STEPS],
    )
    return td, route


def _free_reconstruction_mse(vae: TrajectoryVAE, td: TensorDict, z: torch.Tensor | None = None) -> float:
    observation = td[_keys.OBSERVATION]
    z = vae.embed(td) if z is None else z
    decoded = vae.decoder.rollout(z, observation[:, 0], STEPS - 1, teacher_forcing=0.0)
    return (decoded - observation[:, 1:]).pow(2).mean().item()


@pytest.fixture(scope="module")
def fitted():
    """Fits the whole model for 300 steps on 256 trajectories (about 10 s on one thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        generator = torch.Generator().manual_seed(0)
        torch.manual_seed(0)
        train, train_route = two_route_trajectories(256, generator)
        test, test_route = two_route_trajectories(64, generator)
        vae = TrajectoryVAE.from_dims(OBS_DIM, hidden_size=32)
        actor = ZConditionedActor(OBS_DIM, ACT_DIM)
        loss = TrajectoryEmbeddingLoss(vae, actor)
        optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
        with torch.no_grad():
            initial_mse = _free_reconstruction_mse(vae, test)
        for _ in range(300):
            out = loss(train[torch.randint(0, 256, (64,))])
            total = sum(out[key] for key in LOSS_TERMS)
            optimizer.zero_grad()
            total.backward()
            optimizer.step()
        vae.eval()
        yield {
            "vae": vae,
            "actor": actor,
            "train": (train, train_route),
            "test": (test, test_route),
            "initial_mse": initial_mse,
        }
    finally:
        torch.set_num_threads(threads)


@torch.no_grad()
def test_fit_embeddings_separate_the_routes(fitted):
    vae = fitted["vae"]
    (train, train_route), (test, test_route) = fitted["train"], fitted["test"]
    z_train, z_test = vae.embed(train), vae.embed(test)
    centroids = torch.stack([z_train[train_route == k].mean(0) for k in (0, 1)])
    nearest_centroid = (torch.cdist(z_test, centroids).argmin(1) == test_route).float().mean().item()
    nearest_neighbour = (
        (train_route[torch.cdist(z_test, z_train).argmin(1)] == test_route).float().mean().item()
    )
    assert nearest_centroid >= 0.95
    assert nearest_neighbour >= 0.95


@torch.no_grad()
def test_fit_reconstruction_error_falls_and_uses_z(fitted):
    vae = fitted["vae"]
    test, _ = fitted["test"]
    observation = test[_keys.OBSERVATION]
    predict_s0 = (observation[:, 1:] - observation[:, :1]).pow(2).mean().item()
    mse = _free_reconstruction_mse(vae, test)
    assert mse < 0.2 * fitted["initial_mse"]
    assert mse < 0.1 * predict_s0
    # The decoder relies on z: the code of the neighbouring trajectory (the other route) decodes much worse.
    other_route = _free_reconstruction_mse(vae, test, z=vae.embed(test).roll(1, 0))
    assert other_route > 3 * mse


@torch.no_grad()
def test_fit_z_aligned_actor_reproduces_the_route(fitted):
    vae, actor = fitted["vae"], fitted["actor"]
    test, test_route = fitted["test"]
    z = vae.embed(test)
    position, velocity = test[_keys.POSITION][:, 0].clone(), torch.zeros(len(z), 2)
    heights = []
    for _ in range(STEPS):
        td = TensorDict(
            {_keys.OBSERVATION: _observation(position, velocity), _keys.Z: z}, batch_size=[len(z)]
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            action = actor(td)[_keys.ACTION]
        velocity = DT * action
        position = position + velocity
        heights.append(position[:, 1])
    route = (torch.stack(heights, 1)[:, : STEPS // 2].mean(1) > 0).long()
    assert (route == test_route).float().mean().item() >= 0.9
    # ... and a population member cloned with that z drives the same way.
    agent = actor.clone_with_fixed_z(z[1])
    td = TensorDict({_keys.OBSERVATION: _observation(test[_keys.POSITION][1:2, 0], torch.zeros(1, 2))}, [1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        cloned = agent(td.clone())[_keys.ACTION]
        reference = actor(td.set(_keys.Z, z[1:2]))[_keys.ACTION]
    torch.testing.assert_close(cloned, reference)
