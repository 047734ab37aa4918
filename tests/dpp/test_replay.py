"""DPPSampler: diverse, good replay batches inside TorchRL's buffers; TensorPrioritizedSampler, PER without C++."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ListStorage, ReplayBuffer, TensorDictReplayBuffer

from torchrl_htse.dpp import DPPSampler, TensorPrioritizedSampler

SIZE = 2000


def clustered(seed: int = 0) -> TensorDict:
    """95% of the entries in one tight cluster at the origin, 5% spread over [-5, 5]^2."""
    g = torch.Generator().manual_seed(seed)
    position = 0.05 * torch.randn(SIZE, 2, generator=g)
    spread = torch.rand(SIZE, generator=g) < 0.05
    position[spread] = 10 * torch.rand(int(spread.sum()), 2, generator=g) - 5
    reward = torch.randn(SIZE, 1, generator=g)
    return TensorDict({"position": position, ("next", "reward"): reward}, batch_size=[SIZE])


def buffer(sampler, data: TensorDict | None = None, seed: int = 0) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(SIZE), sampler=sampler, batch_size=64)
    rb.extend(clustered() if data is None else data)
    torch.manual_seed(seed)
    return rb


def mean_pairwise_distance(position: torch.Tensor) -> float:
    return torch.cdist(position, position).mean().item()


def test_returns_the_batch_size_of_valid_distinct_indices():
    sampler = DPPSampler(SIZE, "position")
    rb = buffer(sampler)
    index, info = sampler.sample(rb.storage, 64)
    assert index.shape == (64,) and index.dtype == torch.long and info == {}
    assert 0 <= index.min() and index.max() < SIZE
    assert index.unique().numel() == 64, "duplicates in the pool have no diversity gain"
    assert sampler.num_greedy == 64


def test_batches_are_more_diverse_than_uniform_on_a_clustered_buffer():
    rb_dpp = buffer(DPPSampler(SIZE, "position", theta=0.0))
    rb_uniform = ReplayBuffer(storage=LazyTensorStorage(SIZE), batch_size=64)
    rb_uniform.extend(clustered())
    dpp = [rb_dpp.sample()["position"] for _ in range(10)]
    uniform = [rb_uniform.sample()["position"] for _ in range(10)]
    # a uniform batch is ~95% cluster (distance ~0) and ~3 spread points; the DPP takes every spread
    # point of its pool (~13 of 256) and spreads the rest over the cluster
    distance = {
        name: sum(map(mean_pairwise_distance, b)) / 10 for name, b in (("dpp", dpp), ("uniform", uniform))
    }
    assert distance["dpp"] > 2 * distance["uniform"]
    outside = sum((b.norm(dim=-1) > 0.5).float().mean().item() for b in dpp) / 10
    assert outside > 0.12, "the rare region is over-represented, not left at its 5%"
    spread_in_cluster = [b[b.norm(dim=-1) < 0.5].std(0).mean().item() for b in (dpp[0], uniform[0])]
    assert spread_in_cluster[0] > 1.2 * spread_in_cluster[1], "within the cluster too, picks spread out"


def test_theta_near_one_prefers_high_quality():
    data = clustered()
    reward = data["next", "reward"].squeeze(-1)
    means = {}
    for theta in (0.0, 0.95):
        rb = buffer(DPPSampler(SIZE, "position", quality_key=("next", "reward"), theta=theta), data)
        means[theta] = sum(rb.sample()["next", "reward"].mean().item() for _ in range(5)) / 5
    assert means[0.95] > means[0.0] + 0.5
    assert means[0.95] > reward.mean().item() + 0.8  # near the top quarter of a 4x pool


def test_td_errors_from_update_tensordict_priority_are_the_quality():
    sampler = DPPSampler(SIZE, "position", theta=0.9)
    rb = buffer(sampler)
    batch = rb.sample(256)
    # a loss writes "td_error"; the buffer hands it to the sampler as the priority
    batch["td_error"] = (batch["index"] % 2).float() * 10  # odd storage entries have large TD errors
    rb.update_tensordict_priority(batch)
    stored = sampler._sum_tree[batch["index"]]
    assert torch.allclose(stored, batch["td_error"] + 1e-8)
    updated = set(batch["index"].tolist())
    picks = [i for _ in range(5) for i in rb.sample(64)["index"].tolist() if i in updated]
    assert sum(i % 2 for i in picks) > 0.8 * len(picks), "high TD errors win at theta 0.9"


def test_new_entries_get_the_largest_priority_seen():
    sampler = DPPSampler(SIZE, "position")
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(SIZE), sampler=sampler)
    rb.extend(clustered()[:10])
    rb.update_priority(torch.arange(10), torch.arange(10.0))
    rb.extend(clustered()[10:12])
    assert sampler._sum_tree[torch.tensor([10, 11])].tolist() == pytest.approx([9.0, 9.0])


def test_state_dict_round_trip_keeps_priorities_and_options():
    sampler = DPPSampler(SIZE, "position", theta=0.3, pool_factor=2, similarity="rbf", lengthscale=0.5)
    rb = buffer(sampler)
    rb.update_priority(torch.arange(5), torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]))
    state = sampler.state_dict()
    fresh = DPPSampler(SIZE, "other")
    fresh.load_state_dict(state)
    assert (fresh.embedding_key, fresh.theta, fresh.pool_factor, fresh.lengthscale) == (
        "position",
        0.3,
        2,
        0.5,
    )
    assert torch.equal(fresh._sum_tree[torch.arange(SIZE)], sampler._sum_tree[torch.arange(SIZE)])
    rb.update_priority(torch.arange(5), torch.zeros(5))  # the saved state is a copy
    assert fresh._sum_tree[torch.arange(5)].tolist() == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0])
    # a buffer with the restored sampler draws the same batch from the same seed
    other = buffer(fresh)
    other.storage.load_state_dict(rb.storage.state_dict())
    fresh.load_state_dict(sampler.state_dict())
    torch.manual_seed(3)
    first = rb.sample()["index"]
    torch.manual_seed(3)
    assert torch.equal(other.sample()["index"], first)
    with pytest.raises(ValueError, match="'dpp' options"):
        fresh.load_state_dict({**state, "dpp": {"theta": 0.5}})
    with pytest.raises(ValueError, match="theta"):
        fresh.load_state_dict({**state, "dpp": {**state["dpp"], "theta": 1.0}})


def test_cosine_similarity_and_a_pool_of_one_factor():
    g = torch.Generator().manual_seed(0)
    data = TensorDict(z=torch.randn(SIZE, 4, 4, generator=g), batch_size=[SIZE])  # any shape: flattened
    sampler = DPPSampler(SIZE, "z", similarity="cosine", theta=0.0)
    rb = buffer(sampler, data)
    assert rb.sample(32).batch_size == (32,) and sampler.num_greedy == 16, "16 directions, then the fill"
    uniform = DPPSampler(SIZE, "z", pool_factor=1)
    torch.manual_seed(1)
    index, _ = uniform.sample(rb.storage, 8)
    torch.manual_seed(1)
    assert torch.equal(index, torch.randint(SIZE, (8,)))  # pool_factor 1: the pool is the batch


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_capacity": 0}, "max_capacity"),
        ({"embedding_key": ""}, "embedding_key"),
        ({"embedding_key": 3}, "embedding_key"),
        ({"quality_key": ("next", 2)}, "quality_key"),
        ({"theta": 1.0}, "theta"),
        ({"pool_factor": 0}, "pool_factor"),
        ({"pool_factor": 2.5}, "pool_factor"),
        ({"similarity": "l2"}, "similarity"),
        ({"lengthscale": -1.0}, "lengthscale"),
        ({"lengthscale": 1.0, "similarity": "cosine"}, "lengthscale"),
        ({"quality_scale": "log"}, "quality_scale"),
        ({"reduction": "sum"}, "reduction"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, match):
    args = {"max_capacity": SIZE, "embedding_key": "position", **kwargs}
    with pytest.raises(ValueError, match=match):
        DPPSampler(args.pop("max_capacity"), args.pop("embedding_key"), **args)


def test_bad_storages_and_entries_are_refused_naming_them():
    with pytest.raises(RuntimeError, match="empty storage"):
        DPPSampler(SIZE, "position").sample(LazyTensorStorage(SIZE), 4)
    rb = buffer(DPPSampler(SIZE, "velocity"))
    with pytest.raises(ValueError, match="embedding_key 'velocity' is not in the storage"):
        rb.sample()
    rb = buffer(DPPSampler(SIZE, "position", quality_key="position"))
    with pytest.raises(ValueError, match="one scalar per entry"):
        rb.sample()
    data = clustered()
    data["position"][0] = float("nan")
    rb = buffer(DPPSampler(SIZE, "position", pool_factor=SIZE), data)
    with pytest.raises(ValueError, match="NaN or inf"):
        rb.sample(8)
    listed = ReplayBuffer(storage=ListStorage(10), sampler=DPPSampler(10, "position"))
    listed.extend([torch.zeros(2)] * 3)
    with pytest.raises(ValueError, match="tensordict storage"):
        listed.sample(2)


def test_tensor_prioritized_sampler_samples_by_priority_with_weights():
    sampler = TensorPrioritizedSampler(8, alpha=1.0, beta=1.0)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), sampler=sampler)
    rb.extend(TensorDict(x=torch.arange(2), batch_size=[2]))  # 2 of 8 entries written
    rb.update_priority(torch.arange(2), torch.tensor([1.0, 3.0]))
    torch.manual_seed(0)
    sample, info = rb.sample(4000, return_info=True)
    share = (sample["x"] == 1).float().mean().item()
    assert set(sample["x"].unique().tolist()) == {0, 1}
    assert share == pytest.approx(0.75, abs=0.03)
    weight = info["priority_weight"]
    assert torch.allclose(weight[sample["x"] == 1], torch.tensor(1 / 3)), "(p / p_min) ** -beta"
    copy = TensorPrioritizedSampler(8, alpha=1.0, beta=1.0)
    copy.load_state_dict(sampler.state_dict())
    assert torch.equal(copy._sum_tree[torch.arange(8)], sampler._sum_tree[torch.arange(8)])
