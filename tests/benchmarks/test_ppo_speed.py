"""benchmarks/ppo_speed.py's fused reference computes ClipPPOLoss's GAE, gradients and update."""

from __future__ import annotations

import copy
import importlib.util
import sys

import pytest
import torch
from helpers import ROOT, clip_ppo_grads, grads, make_recipe_ppo, point_batch_with_gae
from tensordict import TensorDict

sys.path.insert(0, str(ROOT / "benchmarks"))  # ppo_speed imports its sibling _results


_spec = importlib.util.spec_from_file_location("ppo_speed", ROOT / "benchmarks" / "ppo_speed.py")


ppo_speed = importlib.util.module_from_spec(_spec)


_spec.loader.exec_module(ppo_speed)


N, E, T, B = 3, 4, 32, 64


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, T] with GAE entries (random initial policies)."""
    return point_batch_with_gae(make_recipe_ppo(seed=7), N, E, T)


def test_reference_gae_and_gradients_equal_clip_ppo_loss(batch):
    ppo = make_recipe_ppo(seed=1)
    reference = ppo_speed.ReferencePPO(
        ppo.actor_population, ppo.critic_population, lr=3e-4, minibatch_size=B, num_epochs=1,
        gamma=0.99, lmbda=0.95,
    )  # fmt: skip
    data = batch.clone()
    with torch.no_grad():
        ppo.advantage_module(data)
    advantage, target = reference.gae(data)
    torch.testing.assert_close(advantage, data["advantage"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(target, data["value_target"], rtol=1e-5, atol=1e-5)

    idx = torch.randperm(E * T, generator=torch.Generator().manual_seed(0))[:B]
    expected = clip_ppo_grads(ppo, data.reshape(N, -1)[:, idx])
    objective, critic = reference.losses(reference.rows(data)[:, idx])
    (objective + critic).sum().backward()
    for ours, theirs in zip(grads(reference.params), expected, strict=True):
        torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-6)


def test_reference_update_runs_and_moves_the_weights(batch):
    ppo = make_recipe_ppo(seed=5)
    reference = ppo_speed.ReferencePPO(
        ppo.actor_population, ppo.critic_population, lr=1e-3, minibatch_size=B, num_epochs=1,
        gamma=0.99, lmbda=0.95,
    )  # fmt: skip
    before = copy.deepcopy([p.detach() for p in reference.params])
    reference.update(batch.clone())
    assert all((p != q).any() for p, q in zip(reference.params, before, strict=True))
