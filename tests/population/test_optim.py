"""PopulationAdam and clip_grad_norm_per_agent: each agent's slice is stepped and clipped as its own
optimiser would, and one agent's state resets alone."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchrl_htse.population import PopulationAdam, clip_grad_norm_per_agent

N = 3


def test_population_adam_matches_one_adam_per_agent_and_resets_one_agent():
    torch.manual_seed(0)
    stacked = nn.Parameter(torch.randn(N, 5, 2))
    singles = [nn.Parameter(stacked.data[i].clone()) for i in range(N)]
    opt = PopulationAdam([stacked], N, lr=0.05)
    adams = [torch.optim.Adam([p], lr=0.05) for p in singles]
    grads = torch.randn(8, N, 5, 2)
    for k, g in enumerate(grads):
        if k == 4:  # agent 1 is mutated: fresh optimiser state for it only
            opt.reset_agent(1)
            adams[1] = torch.optim.Adam([singles[1]], lr=0.05)
        stacked.grad = g.clone()
        opt.step()
        for i in range(N):
            singles[i].grad = g[i].clone()
            adams[i].step()
    for i in range(N):
        torch.testing.assert_close(stacked.data[i], singles[i].data)
    assert opt.agent_steps(stacked).tolist() == [8, 4, 8]


def test_population_adam_rejects_unstacked_parameters():
    with pytest.raises(ValueError, match="leading agent dimension"):
        PopulationAdam([nn.Parameter(torch.zeros(N + 1, 2))], N)
    with pytest.raises(ValueError, match="agent"):
        PopulationAdam([nn.Parameter(torch.zeros(N, 2))], N).reset_agent(N)


def test_clip_grad_norm_per_agent_matches_torch_per_agent():
    torch.manual_seed(0)
    params = [torch.randn(N, 4, 3, requires_grad=True), torch.randn(N, 3, requires_grad=True)]
    for p in params:
        p.grad = torch.randn_like(p) * torch.tensor([0.01, 1.0, 10.0]).view(N, *([1] * (p.dim() - 1)))
    expected = []
    for i in range(N):
        slices = [p.grad[i].clone().requires_grad_() for p in params]
        copies = [torch.zeros_like(s, requires_grad=True) for s in slices]
        for c, s in zip(copies, slices):
            c.grad = s.detach().clone()
        torch.nn.utils.clip_grad_norm_(copies, 0.5)
        expected.append([c.grad for c in copies])
    norms = clip_grad_norm_per_agent(params, 0.5, N)
    assert norms.shape == (N,) and norms[0] < 0.5 < norms[2]
    for i in range(N):
        for p, ref in zip(params, expected[i]):
            torch.testing.assert_close(p.grad[i], ref)
