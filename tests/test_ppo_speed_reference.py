"""benchmarks/ppo_speed.py's fused reference and PopulationPPO's fused path compute ClipPPOLoss's update."""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from helpers import collect_point_batch
from tensordict import TensorDict

from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import PopulationConfig, make_critics, make_policy_nets
from torchrl_htse.modules import ZConditionedActor, make_population_actor
from torchrl_htse.modules._tanh_normal import TanhNormalMath
from torchrl_htse.population import PopulationPPO

ROOT = Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # ppo_speed imports its sibling _results
_spec = importlib.util.spec_from_file_location("ppo_speed", ROOT / "benchmarks" / "ppo_speed.py")
ppo_speed = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ppo_speed)

N, E, T, B = 3, 4, 32, 64


def make_ppo(seed: int = 0, *, nets=None, **kwargs) -> PopulationPPO:
    """A PopulationPPO as the recipes build it (MLP (64, 64) actors and critics, TanhNormal)."""
    torch.manual_seed(seed)
    nets = make_policy_nets(PopulationConfig(num_agents=N)) if nets is None else nets
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    return PopulationPPO(actor, make_critics(N, 6), generator=torch.Generator().manual_seed(seed), **kwargs)


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, T] with GAE entries (random initial policies)."""
    ppo = make_ppo(seed=7)
    data = collect_point_batch(ppo.actor, N, E, T)
    with torch.no_grad():
        ppo.advantage_module(data)
    return data


def grads(params: list[torch.Tensor]) -> list[torch.Tensor]:
    out = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    return out


def clip_ppo_grads(ppo: PopulationPPO, minibatch: TensorDict) -> list[torch.Tensor]:
    """Gradients of the summed per-agent ClipPPOLoss (objective + value loss) on one minibatch."""
    out = ppo.loss_module(minibatch)
    loss = sum(v.reshape(N, -1).mean(-1) for k, v in out.items() if k.startswith("loss_")).sum()
    loss.backward()
    return grads(ppo._params)


def test_reference_gae_and_gradients_equal_clip_ppo_loss(batch):
    ppo = make_ppo(seed=1)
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
    ppo = make_ppo(seed=2, nets=nets)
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
    fused, plain = make_ppo(seed=4), make_ppo(seed=4)
    plain._fused = None
    stats = [ppo.update(batch.clone()) for ppo in (fused, plain)]
    for k in ("loss_objective", "loss_critic", "grad_norm", "kl", "clip_fraction", "explained_variance"):
        torch.testing.assert_close(stats[0][k], stats[1][k], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(fused.actor_population.params.data, plain.actor_population.params.data)
    torch.testing.assert_close(fused.critic_population.params.data, plain.critic_population.params.data)


def test_fused_path_is_kept_off_where_it_does_not_apply():
    assert make_ppo(entropy_coeff=0.01)._fused is None  # the entropy bonus samples
    assert make_ppo(loss_kwargs={"clip_value": 0.5})._fused is None
    ppo = make_ppo(extra_loss=lambda td: td["observation"].sum() * 0.0)
    assert ppo._fused is None


@pytest.fixture(params=["unit", "other"])
def kwargs(request) -> dict:
    """TanhNormal's distribution_kwargs on [-1, 1] and on a box that needs its affine transform."""
    low, high = (
        (-1.0, 1.0)
        if request.param == "unit"
        else (torch.tensor([-2.0, 0.0, -1.0]), torch.tensor([2.0, 3.0, 1.0]))
    )
    return {"low": low, "high": high, "tanh_loc": True, "upscale": 5.0}


def test_tanh_normal_math_samples_and_scores_as_tanh_normal(kwargs):
    """Same draws from the generator, same actions, same log-probabilities, to the bit."""
    from torchrl.modules import TanhNormal

    math = TanhNormalMath.from_kwargs(kwargs)
    loc, scale = torch.randn(5, 3) * 4, torch.rand(5, 3) + 0.1
    torch.manual_seed(0)
    action = TanhNormal(loc, scale, **kwargs).rsample()
    torch.manual_seed(0)
    ours = math.sample(math.location(loc), scale)
    assert torch.equal(ours, action)
    expected = TanhNormal(loc, scale, **kwargs).log_prob(action.clone())
    assert torch.equal(math.log_prob(math.location(loc), scale, *math.pre_image(action)), expected)


def test_the_deterministic_action_is_tanh_normals_to_the_bit(kwargs):
    """The evaluations' fast path: TanhNormal's deterministic sample and its log-probability, also where tanh saturates."""
    from tensordict.nn import TensorDictModule
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import TanhNormal

    from torchrl_htse.modules import ReplayScoredActor

    math = TanhNormalMath.from_kwargs(kwargs)
    loc = torch.cat([torch.randn(5, 3) * 4, torch.full((1, 3), 50.0), torch.full((1, 3), -50.0)])
    dist = TanhNormal(loc, torch.rand(7, 3) + 0.1, **kwargs)
    assert torch.equal(math.squash(math.location(loc)), dist.deterministic_sample)

    net = TensorDictModule(lambda obs: (obs * 40.0, obs.abs() + 0.1), ["observation"], ["loc", "scale"])
    actor = ReplayScoredActor(
        net,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs=kwargs,
        return_log_prob=True,
    )
    assert actor._tanh_normal is not None, "the fast path applies"
    td = TensorDict(observation=torch.randn(64, 3), batch_size=[64])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(td.clone())
    expected = actor.get_dist(out).deterministic_sample
    assert torch.equal(out["action"], expected)
    assert torch.equal(out["action_log_prob"], actor.get_dist(out).log_prob(expected.clone()))


def test_reference_update_runs_and_moves_the_weights(batch):
    ppo = make_ppo(seed=5)
    reference = ppo_speed.ReferencePPO(
        ppo.actor_population, ppo.critic_population, lr=1e-3, minibatch_size=B, num_epochs=1,
        gamma=0.99, lmbda=0.95,
    )  # fmt: skip
    before = copy.deepcopy([p.detach() for p in reference.params])
    reference.update(batch.clone())
    assert all((p != q).any() for p, q in zip(reference.params, before, strict=True))
