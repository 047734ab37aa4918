"""TanhNormalMath samples, scores and takes the deterministic action as TorchRL's TanhNormal, to the bit."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.modules._tanh_normal import TanhNormalMath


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
