"""PopulationPPO's fused path computes ClipPPOLoss's losses, gradients and update, and stays off where it
does not apply."""

from __future__ import annotations

import pytest
import torch
from helpers import clip_ppo_grads, grads, make_recipe_ppo, point_batch_with_gae
from tensordict import TensorDict

from torchrl_htse.experiment import PopulationConfig, make_policy_nets
from torchrl_htse.modules import ZConditionedActor

N, E, T, B = 3, 4, 32, 64


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, T] with GAE entries (random initial policies)."""
    return point_batch_with_gae(make_recipe_ppo(seed=7), N, E, T)


@pytest.mark.parametrize(
    ("z_actor", "max_scale"), [(False, None), (True, None), (False, 0.5), (True, 0.5)],
    ids=["mlp", "fixed-z", "mlp-capped", "fixed-z-capped"],
)  # fmt: skip
def test_fused_losses_equal_clip_ppo_loss(batch, z_actor, max_scale):
    nets = make_policy_nets(PopulationConfig(num_agents=N, max_action_scale=max_scale))
    if z_actor:  # HTSE's agents: clones of the z-aligned policy, each with its own z buffer
        torch.manual_seed(3)
        z = ZConditionedActor(6, 2, max_scale=max_scale)
        nets = [z.clone_with_fixed_z(torch.randn(8)).module[0] for _ in range(N)]
    ppo = make_recipe_ppo(seed=2, nets=nets)
    assert ppo._fused is not None
    flat = batch.reshape(N, -1)
    idx = torch.arange(B)
    expected_out = ppo.loss_module(flat[:, idx])
    expected = {
        k: v.reshape(N, -1).mean(-1).detach() for k, v in expected_out.items() if k.startswith("loss_")
    }
    expected_grads = clip_ppo_grads(ppo, flat[:, idx])
    rows, columns = ppo._fused.rows(flat)
    losses = ppo._fused.losses(rows[:, idx], columns)
    assert losses.keys() == expected.keys()
    for k in expected:
        torch.testing.assert_close(losses[k], expected[k], rtol=1e-5, atol=1e-6)
    sum(losses.values()).sum().backward()
    for ours, theirs in zip(grads(ppo._params), expected_grads, strict=True):
        torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-6)


def test_fused_update_equals_the_loss_module_update(batch):
    """Same seeds, same batch: the fused path trains and reports as ClipPPOLoss does."""
    fused, plain = make_recipe_ppo(seed=4), make_recipe_ppo(seed=4)
    plain._fused = None
    stats = [ppo.update(batch.clone()) for ppo in (fused, plain)]
    for k in ("loss_objective", "loss_critic", "grad_norm", "kl", "clip_fraction", "explained_variance"):
        torch.testing.assert_close(stats[0][k], stats[1][k], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(fused.actor_population.params.data, plain.actor_population.params.data)
    torch.testing.assert_close(fused.critic_population.params.data, plain.critic_population.params.data)


def test_fused_path_is_kept_off_where_it_does_not_apply():
    assert make_recipe_ppo(entropy_coeff=0.01)._fused is None  # the entropy bonus samples
    assert make_recipe_ppo(loss_kwargs={"clip_value": 0.5})._fused is None
    ppo = make_recipe_ppo(extra_loss=lambda td: td["observation"].sum() * 0.0)
    assert ppo._fused is None
