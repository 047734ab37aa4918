"""Per-agent optimisation of stacked parameters: Adam with one step count per agent, per-agent clipping.

Every parameter here has a leading agent dimension of size N (a :class:`PopulationModule`'s
stacked parameters). One optimiser step updates all agents at once, but the state is per agent:
agent ``i``'s moments and step count live in slice ``i``, so :meth:`PopulationAdam.reset_agent`
gives one mutated agent a fresh optimiser while the others keep theirs.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from torchrl_htse._validation import check_positive_int

__all__ = ["PopulationAdam", "clip_grad_norm_per_agent"]


def _check_agent_params(params: list[torch.Tensor], num_agents: int, name: str) -> None:
    for k, p in enumerate(params):
        if p.dim() < 1 or p.shape[0] != num_agents:
            raise ValueError(
                f"{name}: parameter {k} has shape {list(p.shape)}, expected a leading agent dimension "
                f"of size num_agents={num_agents} (stacked per-agent parameters); a parameter shared "
                "by all agents would couple them."
            )


class PopulationAdam(torch.optim.Optimizer):
    """Adam over stacked per-agent parameters, with per-agent step counts and resettable state.

    For each agent the update is exactly :class:`torch.optim.Adam`'s (bias correction included),
    as if every agent had its own optimiser; one call updates all of them.

    Args:
        params: tensors (or parameter groups) whose leading dimension is the agent dimension.
        num_agents: the population size N.

    Keyword Args:
        lr: learning rate. Defaults to 3e-4 (the paper's PPO setting).
        betas: Adam's moment coefficients. Defaults to (0.9, 0.999).
        eps: added to the denominator. Defaults to 1e-8.

    Raises:
        ValueError: if a parameter has no leading dimension of size N, or a hyperparameter is out of
            range.

    Examples:
        >>> import torch
        >>> weight = torch.nn.Parameter(torch.ones(3, 2))  # 3 agents, 2 weights each
        >>> opt = PopulationAdam([weight], num_agents=3, lr=0.1)
        >>> weight.grad = torch.ones(3, 2)
        >>> opt.step()
        >>> opt.reset_agent(1)  # agent 1's moments and step count are zeroed
        >>> opt.agent_steps(weight).tolist()
        [1, 0, 1]
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict],
        num_agents: int,
        *,
        lr: float = 3e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        check_positive_int("num_agents", num_agents)
        if not lr > 0:
            raise ValueError(f"lr: expected a positive float, got {lr!r}.")
        if not (0 <= betas[0] < 1 and 0 <= betas[1] < 1):
            raise ValueError(f"betas: expected two floats in [0, 1), got {betas!r}.")
        if not eps >= 0:
            raise ValueError(f"eps: expected a non-negative float, got {eps!r}.")
        self.num_agents = num_agents
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps})
        for group in self.param_groups:
            _check_agent_params(group["params"], num_agents, "params")

    def _state(self, p: torch.Tensor) -> dict:
        state = self.state[p]
        if not state:
            state["step"] = torch.zeros(self.num_agents, dtype=torch.int64, device=p.device)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        return state

    @torch.no_grad()
    def step(self, closure=None):
        """Performs one Adam step for every agent at once (tensors without a gradient are skipped)."""
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if any(p.grad.is_sparse for p in params):
                raise ValueError("params: sparse gradients are not supported.")
            if params:
                self._update(group, params)
        return loss

    def _update(self, group: dict, params: list[torch.Tensor]) -> None:
        """Adam on ``params`` with one multi-tensor operation per step of the formula.

        Per parameter and agent this is ``m = lerp(m, g, 1 - beta1)``, ``v = beta2 v + (1 - beta2) g^2``,
        ``p -= lr m / ((sqrt(v) / sqrt(1 - beta2^t) + eps) (1 - beta1^t))``, with ``t`` the agent's step.
        """
        beta1, beta2 = group["betas"]
        states = [self._state(p) for p in params]
        grads = [p.grad for p in params]
        exp_avgs = [state["exp_avg"] for state in states]
        exp_avg_sqs = [state["exp_avg_sq"] for state in states]
        steps = [state["step"] for state in states]
        torch._foreach_add_(steps, 1)
        bias1, bias2_sqrt = self._bias_corrections(params, steps, beta1, beta2)
        torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1 - beta2)
        denoms = torch._foreach_sqrt(exp_avg_sqs)
        torch._foreach_div_(denoms, bias2_sqrt)
        torch._foreach_add_(denoms, group["eps"])
        torch._foreach_mul_(denoms, bias1)
        torch._foreach_addcdiv_(params, exp_avgs, denoms, value=-group["lr"])

    def _bias_corrections(
        self, params: list[torch.Tensor], steps: list[torch.Tensor], beta1: float, beta2: float
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per parameter, ``1 - beta1^t`` and ``sqrt(1 - beta2^t)`` of every agent, shaped to broadcast over it."""
        stacked = torch.stack(steps)
        bias1, bias2_sqrt = [], []
        by_dtype: dict[torch.dtype, tuple[torch.Tensor, torch.Tensor]] = {}
        for k, p in enumerate(params):
            if p.dtype not in by_dtype:
                t = stacked.to(p.dtype)
                by_dtype[p.dtype] = (1 - beta1**t, (1 - beta2**t).sqrt())
            first, second = by_dtype[p.dtype]
            view = (self.num_agents,) + (1,) * (p.dim() - 1)
            bias1.append(first[k].view(view))
            bias2_sqrt.append(second[k].view(view))
        return bias1, bias2_sqrt

    @torch.no_grad()
    def reset_agent(self, agent: int) -> None:
        """Zeroes agent ``agent``'s moments and step count, as for a freshly created optimiser.

        Raises:
            ValueError: if ``agent`` is not in ``[0, N)``.
        """
        if not isinstance(agent, int) or isinstance(agent, bool) or not 0 <= agent < self.num_agents:
            raise ValueError(f"agent: expected an integer in [0, {self.num_agents}), got {agent!r}.")
        for state in self.state.values():
            if state:
                state["step"][agent] = 0
                state["exp_avg"][agent].zero_()
                state["exp_avg_sq"][agent].zero_()

    def agent_steps(self, param: torch.Tensor) -> torch.Tensor:
        """The per-agent step counts of ``param`` (zeros before the first step)."""
        state = self.state.get(param)
        if not state:
            return torch.zeros(self.num_agents, dtype=torch.int64)
        return state["step"].clone()


@torch.no_grad()
def clip_grad_norm_per_agent(
    params: Iterable[torch.Tensor] | nn.Module, max_norm: float, num_agents: int
) -> torch.Tensor:
    """Clips each agent's gradient to an L2 norm of at most ``max_norm``, in place.

    Agent ``i``'s norm is taken over slice ``i`` of every parameter (all its parameters together,
    as :func:`torch.nn.utils.clip_grad_norm_` does for one model), so a large gradient of one agent
    never shrinks another's.

    Args:
        params: stacked parameters with a leading agent dimension of size ``num_agents``, or a module.
        max_norm: the largest allowed norm per agent; ``inf`` only measures.
        num_agents: the population size N.

    Returns:
        The per-agent gradient norms before clipping, shape ``[N]``.

    Raises:
        ValueError: if ``max_norm`` is not positive or a parameter lacks the agent dimension.

    Examples:
        >>> import torch
        >>> w = torch.zeros(2, 3, requires_grad=True)
        >>> w.grad = torch.tensor([[3.0, 4.0, 0.0], [0.3, 0.4, 0.0]])
        >>> clip_grad_norm_per_agent([w], max_norm=1.0, num_agents=2).tolist()
        [5.0, 0.5]
        >>> [round(x, 4) for x in w.grad.norm(dim=1).tolist()]  # agent 0 clipped to 1, agent 1 untouched
        [1.0, 0.5]
    """
    if not max_norm > 0:
        raise ValueError(f"max_norm: expected a positive float, got {max_norm!r}.")
    params = list(params.parameters() if isinstance(params, nn.Module) else params)
    _check_agent_params(params, num_agents, "params")
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(num_agents)
    sq = torch.stack([g.reshape(num_agents, -1).pow(2).sum(1) for g in grads]).sum(0)
    norms = sq.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    views: dict[tuple[int, torch.dtype], torch.Tensor] = {}
    for g in grads:
        if (g.dim(), g.dtype) not in views:
            views[g.dim(), g.dtype] = scale.view((num_agents,) + (1,) * (g.dim() - 1)).to(g.dtype)
    torch._foreach_mul_(grads, [views[g.dim(), g.dtype] for g in grads])
    return norms
