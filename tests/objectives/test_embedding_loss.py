"""TrajectoryEmbeddingLoss (Eq. 5): its terms, keys, layouts, coefficients and gradients, and short fits
whose embeddings separate the routes."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse import _keys
from torchrl_htse.data import trajectory_windows
from torchrl_htse.envs import PointEnv, waypoint_rollout
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss

# pytest-xdist (make test): the fitted model is computed once, on one worker
pytestmark = pytest.mark.xdist_group("objectives")


OBS_DIM, ACT_DIM = 6, 2


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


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


def _scripted_point_routes(num: int, seed: int) -> tuple[TensorDict, torch.Tensor]:
    """POINT episodes steered round the wall, even rows above (class 1), odd rows below (class 2), noisy."""
    generator = torch.Generator().manual_seed(seed)
    side = (torch.arange(num) % 2).float() * 2 - 1
    height = side * (0.7 + 0.1 * torch.rand(num, generator=generator))
    waypoints = torch.stack(
        [
            torch.stack([torch.full((num,), -0.5), height], -1),
            torch.stack([0.5 + 0.1 * torch.rand(num, generator=generator), height], -1),
            torch.tensor([0.7, 0.0]).expand(num, 2),
        ],
        1,
    )
    return waypoint_rollout(PointEnv(num, seed=seed), waypoints, 200), torch.where(side > 0, 1, 2)


@pytest.mark.slow
def test_embedding_model_on_scripted_point_routes():
    """Fit on windows of scripted POINT routes; embeddings separate the routes, clones drive them (~30 s)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_htse.data._windows import window_starts
    from torchrl_htse.envs import point_route_class
    from torchrl_htse.modules import make_population_actor

    def windows_and_labels(rollout, route):
        rows, starts = window_starts(rollout["next", "done"].squeeze(-1), 30, 10)
        return trajectory_windows(rollout, 30, stride=10), route[rows], starts

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train, train_route, train_starts = windows_and_labels(*_scripted_point_routes(256, seed=0))
        test_episodes, test_episode_route = _scripted_point_routes(32, seed=1)
        test, test_route, test_starts = windows_and_labels(test_episodes, test_episode_route)
        vae = TrajectoryVAE.from_dims(6, hidden_size=32)
        actor = ZConditionedActor(
            6, 2, activation_class=torch.nn.ReLU
        )  # ReLU clones the saturated actions closer
        loss = TrajectoryEmbeddingLoss(vae, actor)
        optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
        for _ in range(1000):
            out = loss(train[torch.randint(0, train.shape[0], (64,))])
            total = out["loss_reconstruction"] + out["loss_kl"] + out["loss_contrastive"] + out["loss_bc"]
            optimizer.zero_grad()
            total.backward()
            optimizer.step()

        with torch.no_grad():
            z_train, z_test = vae.embed(train), vae.embed(test)
            nearest = train_route[torch.cdist(z_test, z_train).argmin(1)]
            assert (nearest == test_route).float().mean() >= 0.95
            # Windows from the same phase of the episode (here the first ones) cluster by route.
            first, first_train = test_starts == 0, train_starts == 0
            centroids = torch.stack([z_train[first_train & (train_route == k)].mean(0) for k in (1, 2)])
            nearest_centroid = torch.cdist(z_test[first], centroids).argmin(1) + 1
            assert (nearest_centroid == test_route[first]).float().mean() >= 0.95
            observation = test[_keys.OBSERVATION]
            decoded = vae.decoder.rollout(z_test, observation[:, 0], 30)
            predict_s0 = (observation[:, 1:] - observation[:, :1]).pow(2).mean()
            assert (decoded - observation[:, 1:]).pow(2).mean() < 0.2 * predict_s0

            # Each held-out episode's first window gives z; a population of fixed-z clones drives POINT.
            agents = [actor.clone_with_fixed_z(z) for z in z_test[first]]
            population = make_population_actor(
                [agent.module[0] for agent in agents], agents[0].spec["action"]
            )
            env = PointEnv((len(agents), 1), seed=1)
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                rollout = env.rollout(80, population, break_when_any_done=False)
            routes = point_route_class(rollout["next", _keys.POSITION]).squeeze(1)
            assert (routes == test_route[first]).float().mean() >= 0.8
    finally:
        torch.set_num_threads(threads)
