"""Trajectory windows, the trajectory dataset (replay buffer, memmap persistence) and novelty."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse import _keys
from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset, trajectory_novelty, trajectory_windows
from torchrl_htse.envs import PointEnv, waypoint_rollout
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss, trajectory_distance


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _rollout(done_steps: dict[int, list[int]], rows: int = 2, length: int = 20) -> TensorDict:
    done = torch.zeros(rows, length, 1, dtype=torch.bool)
    for row, steps in done_steps.items():
        done[row, steps] = True
    step = torch.arange(float(rows * length)).reshape(rows, length, 1)
    return TensorDict(
        {
            _keys.OBSERVATION: step.expand(rows, length, 6).clone(),
            _keys.POSITION: step.expand(rows, length, 2).clone(),
            _keys.ACTION: torch.zeros(rows, length, 2),
            ("next", "done"): done,
            ("next", "reward"): torch.zeros(rows, length, 1),
        },
        batch_size=[rows, length],
    )


@pytest.fixture(scope="module")
def point_rollout():
    """Four POINT episodes of 200 steps (random actions) and two scripted ones that reach the goal early."""
    env = PointEnv(4, seed=0)
    random = env.rollout(200, break_when_any_done=False)
    scripted_env = PointEnv(2, seed=1)
    scripted = waypoint_rollout(scripted_env, torch.tensor([[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]), 200)
    return random, scripted


# --------------------------------------------------------------------------- windows


def test_windows_stay_inside_episodes():
    rollout = _rollout({0: [6, 13]}, length=20)  # row 0: episodes 0-6, 7-13, 14-19; row 1: 0-19
    windows = trajectory_windows(rollout, window=5)
    starts = windows[_keys.OBSERVATION][:, 0, 0].tolist()
    # row 0: 0 (0-5), 7 (7-12), 14 (14-19); row 1 (offset 20): 20, 25, 30 (30-35); 35 would need 35-40
    assert starts == [0.0, 7.0, 14.0, 20.0, 25.0, 30.0]
    assert windows.batch_size == (6, 6)
    # consecutive steps, nothing else kept than the non-"next" entries
    assert (windows[_keys.OBSERVATION][..., 0].diff(dim=1) == 1).all()
    assert set(windows.keys()) == {_keys.OBSERVATION, _keys.POSITION, _keys.ACTION}


def test_windows_stride_keys_and_leading_dimensions():
    rollout = _rollout({}, rows=6, length=10).reshape(2, 3, 10)
    windows = trajectory_windows(rollout, window=4, stride=1, keys=[_keys.POSITION])
    assert windows.batch_size == (6 * 6, 5)
    assert list(windows.keys()) == [_keys.POSITION]
    torch.testing.assert_close(windows[_keys.POSITION][7], rollout.reshape(6, 10)[_keys.POSITION][1, 1:6])


def test_windows_none_when_episodes_are_too_short():
    rollout = _rollout({0: [2, 5, 8], 1: [3, 7]}, length=10)
    windows = trajectory_windows(rollout, window=4)
    assert windows.batch_size == (0, 5)
    assert trajectory_windows(_rollout({}, length=3), window=4).batch_size == (0, 5)


def test_windows_bad_input():
    rollout = _rollout({})
    with pytest.raises(ValueError, match="window"):
        trajectory_windows(rollout, window=0)
    with pytest.raises(ValueError, match="stride"):
        trajectory_windows(rollout, window=3, stride=0)
    with pytest.raises(ValueError, match="done_key"):
        trajectory_windows(rollout.exclude(("next", "done")), window=3)
    with pytest.raises(ValueError, match="done_key"):
        trajectory_windows(rollout, window=3, done_key=_keys.ACTION)
    with pytest.raises(ValueError, match="time dimension"):
        trajectory_windows(TensorDict({("next", "done"): torch.zeros(1, dtype=torch.bool)}, []), window=3)


def test_windows_of_point_episodes(point_rollout):
    random, scripted = point_rollout
    windows = trajectory_windows(random, window=50)
    assert windows.batch_size == (4 * 3, 51)  # starts 0, 50, 100 of each 200-step episode
    # Episodes that end at the goal, and random ones with a reset inside the rollout.
    for rollout in (scripted, random.reshape(-1)[None, 100:500]):
        windows = trajectory_windows(rollout, window=20, stride=5)
        assert windows.shape[0] > 0
        # Every window is a contiguous piece of one episode: no reset jump (a step moves at most
        # max_speed * dt = 0.05 per axis).
        steps = windows[_keys.POSITION].diff(dim=1).norm(dim=-1)
        assert steps.max() < 0.1


# --------------------------------------------------------------------------- dataset


def test_dataset_extend_sample_and_positions(point_rollout):
    random, scripted = point_rollout
    dataset = TrajectoryDataset(window=50, capacity=100, batch_size=5)
    assert dataset.extend(random) == 12
    assert len(dataset) == 12
    batch = dataset.sample()
    assert batch.batch_size == (5, 51)
    assert set(batch.keys()) == {_keys.OBSERVATION, _keys.POSITION, _keys.ACTION}
    assert dataset.sample(7).batch_size == (7, 51)
    assert dataset.positions().shape == (12, 51, 2)
    torch.testing.assert_close(dataset.positions()[1], random[_keys.POSITION][0, 50:101])
    assert dataset.extend(scripted) == 0  # the scripted episodes reach the goal in fewer than 51 steps


def test_dataset_capacity_overwrites_the_oldest():
    dataset = TrajectoryDataset(window=4, capacity=5)
    dataset.extend(_rollout({}, rows=2, length=10))  # 2 windows per row
    dataset.extend(_rollout({}, rows=2, length=10))
    assert len(dataset) == 5
    assert dataset.windows().batch_size == (5, 5)


def test_dataset_batch_feeds_the_embedding_loss(point_rollout):
    random, _ = point_rollout
    dataset = TrajectoryDataset(window=50, capacity=100, batch_size=8)
    dataset.extend(random)
    loss = TrajectoryEmbeddingLoss(TrajectoryVAE.from_dims(6, hidden_size=8), ZConditionedActor(6, 2))
    out = loss(dataset.sample())
    assert all(torch.isfinite(out[key]) for key in out.keys())


def test_dataset_survives_a_restart(tmp_path):
    dataset = TrajectoryDataset(window=4, capacity=50, path=tmp_path / "data")
    dataset.extend(_rollout({0: [9]}, rows=2, length=20))
    dataset.save()
    stored = dataset.windows().clone()
    del dataset
    reopened = TrajectoryDataset(window=4, capacity=50, path=tmp_path / "data")
    assert len(reopened) == len(stored)
    torch.testing.assert_close(reopened.windows()[_keys.OBSERVATION], stored[_keys.OBSERVATION])
    # ... and keeps growing from there
    reopened.extend(_rollout({}, rows=1, length=10))
    assert len(reopened) == len(stored) + 2
    assert TrajectoryDataset(window=4, capacity=50, path=tmp_path / "elsewhere").__len__() == 0


def test_dataset_bad_input():
    dataset = TrajectoryDataset(window=4, capacity=10)
    with pytest.raises(ValueError, match="empty"):
        dataset.sample()
    with pytest.raises(ValueError, match="lacks the entries"):
        dataset.extend(_rollout({}).exclude(_keys.POSITION))
    with pytest.raises(ValueError, match="path"):
        dataset.save()
    with pytest.raises(ValueError, match="capacity"):
        TrajectoryDataset(window=4, capacity=0)
    with pytest.raises(ValueError, match="window"):
        TrajectoryDataset(window=-1)


# --------------------------------------------------------------------------- novelty


def test_novelty_hand_computed():
    reference = torch.stack([torch.zeros(3, 2), torch.tensor([[3.0, 0.0]] * 3)])  # two constant trajectories
    new = torch.tensor([[[0.0, 4.0]] * 3])  # 3 steps at (0, 4): distance 4 and 5 per step
    assert trajectory_novelty(new, reference, k=1).item() == pytest.approx(12.0)
    assert trajectory_novelty(new, reference, k=2).item() == pytest.approx((12.0 + 15.0) / 2)
    assert trajectory_novelty(new, reference, k=10).item() == pytest.approx(13.5)  # k > M: all references


def test_novelty_chunked_matches_and_stored_trajectories_are_not_novel():
    reference, new = torch.randn(50, 11, 2), torch.randn(7, 11, 2)
    full = trajectory_novelty(new, reference, k=5, chunk_size=4096)
    torch.testing.assert_close(trajectory_novelty(new, reference, k=5, chunk_size=3), full)
    expected = trajectory_distance(new, reference, pairwise=True).topk(5, largest=False).values.mean(1)
    torch.testing.assert_close(full, expected)
    assert (trajectory_novelty(reference[:4], reference, k=1) == 0).all()


def test_novelty_bad_input():
    with pytest.raises(ValueError, match="reference"):
        trajectory_novelty(torch.zeros(2, 3, 2), torch.zeros(0, 3, 2))
    with pytest.raises(ValueError, match="positions"):
        trajectory_novelty(torch.zeros(3, 2), torch.zeros(4, 3, 2))
    with pytest.raises(ValueError, match="T=4"):
        trajectory_novelty(torch.zeros(2, 4, 2), torch.zeros(4, 3, 2))
    with pytest.raises(ValueError, match="k"):
        trajectory_novelty(torch.zeros(2, 3, 2), torch.zeros(4, 3, 2), k=0)


# --------------------------------------------------------------------------- novelty-seeking data policy


def test_novelty_reward_is_handed_out_per_step():
    dataset = TrajectoryDataset(window=3, capacity=10, keys=[_keys.POSITION])
    reference = TensorDict(
        {_keys.POSITION: torch.zeros(1, 4, 2), ("next", "done"): torch.zeros(1, 4, 1, dtype=torch.bool)},
        [1, 4],
    )
    dataset.extend(reference)  # one window staying at the origin
    policy = NoveltySearchPolicy(PointEnv(1, seed=0), dataset, rollout_steps=10, k=3, within_batch=False)
    x = torch.arange(9.0)  # one row moving along x: 9 steps -> windows starting at 0 and 3 (6 needs step 9)
    rollout = TensorDict(
        {
            _keys.POSITION: torch.stack([x, torch.zeros(9)], -1)[None],
            ("next", "done"): torch.zeros(1, 9, 1, dtype=torch.bool),
        },
        [1, 9],
    )
    reward, novelty = policy.novelty_reward(rollout)
    assert reward.shape == (1, 9, 1)
    # the action at step t leads to x = t + 1, at distance t + 1 from the origin; steps 6-8 are in no window
    torch.testing.assert_close(reward[0, :, 0], torch.tensor([1.0, 2, 3, 4, 5, 6, 0, 0, 0]))
    torch.testing.assert_close(
        novelty,
        trajectory_novelty(
            rollout[_keys.POSITION][0, :7].unfold(0, 4, 3).transpose(1, 2), dataset.positions()
        ),
    )


def test_novelty_reward_within_batch_counts_the_other_new_windows():
    dataset = TrajectoryDataset(window=3, capacity=10, keys=[_keys.POSITION])  # empty
    policy = NoveltySearchPolicy(PointEnv(1, seed=0), dataset, rollout_steps=10, k=5, within_batch=True)
    positions = torch.zeros(2, 4, 2)
    positions[0, :, 0] = torch.arange(4.0)  # row 0 moves along x, row 1 stays at the origin
    rollout = TensorDict(
        {_keys.POSITION: positions, ("next", "done"): torch.zeros(2, 4, 1, dtype=torch.bool)}, [2, 4]
    )
    reward, novelty = policy.novelty_reward(rollout)
    # each window's only neighbour is the other one (never itself), k capped at 1
    torch.testing.assert_close(reward[..., 0], torch.tensor([[1.0, 2, 3, 0], [1, 2, 3, 0]]))
    torch.testing.assert_close(novelty, torch.tensor([6.0, 6.0]))


@pytest.mark.parametrize("within_batch", [False, True])
def test_novelty_policy_fills_the_dataset_and_learns(within_batch):
    env = PointEnv(4, seed=0)
    dataset = TrajectoryDataset(window=20, capacity=1000)
    policy = NoveltySearchPolicy(
        env, dataset, rollout_steps=60, minibatch_size=64, epochs=1, within_batch=within_batch
    )
    first = policy.step()  # without within_batch, the empty dataset gives no reward: the step only fills it
    assert first["frames"] == 240 and first["windows_added"] == 4 * 2
    assert ("loss_objective" in first) == within_batch
    before = [p.detach().clone() for p in policy.actor.parameters()]
    second = policy.step()
    assert second["dataset_size"] == 16 and second["novelty"] > 0 and "loss_objective" in second
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.actor.parameters()))
    assert policy.last_rollout["next", "reward"].shape == (4, 60, 1)


def test_novelty_policy_bad_input():
    env = PointEnv(2, seed=0)
    with pytest.raises(ValueError, match="position_key"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5, keys=[_keys.OBSERVATION]))
    with pytest.raises(ValueError, match="env does not write"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5, keys=["xy"]), position_key="xy")
    with pytest.raises(TypeError, match="dataset"):
        NoveltySearchPolicy(env, object())
    with pytest.raises(ValueError, match="rollout_steps"):
        NoveltySearchPolicy(env, TrajectoryDataset(window=5), rollout_steps=0)


@pytest.mark.slow
def test_novelty_policy_covers_more_than_random_and_passes_the_wall_both_ways():
    """POINT, 32 copies x 100 rollouts of 200 steps (640k frames, about 75 s on one thread)."""
    from torchrl_htse.envs import POINT_LAYOUT, point_route_class
    from torchrl_htse.metrics import grid_cells

    def coverage(positions):
        return grid_cells(positions.reshape(-1, 2), POINT_LAYOUT.arena, (20, 20)).unique().numel() / 400

    dataset = TrajectoryDataset(window=50, capacity=100_000)
    policy = NoveltySearchPolicy(
        PointEnv(32, seed=0), dataset, rollout_steps=200, lr=1e-3, entropy_coef=1e-2, minibatch_size=512
    )
    episodes = []
    for _ in range(100):
        policy.step()
        episodes.append(policy.last_rollout[_keys.POSITION])
    episodes = torch.cat(episodes)
    random_env = PointEnv(32, seed=0)
    random = torch.cat(
        [random_env.rollout(200, break_when_any_done=False)[_keys.POSITION] for _ in range(100)]
    )
    assert coverage(episodes) > coverage(random) + 0.15
    assert coverage(dataset.positions()) > coverage(random) + 0.15
    routes = torch.bincount(point_route_class(episodes), minlength=3)
    assert routes[1] > 0 and routes[2] > 0  # above and below the wall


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
