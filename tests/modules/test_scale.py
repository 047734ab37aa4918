"""CappedNormalParamExtractor: the scale stays below its ceiling with a gradient everywhere."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.modules import ZConditionedActor


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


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
