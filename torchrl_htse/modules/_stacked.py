"""A population's network as batched matrix products over its stacked parameters (no vmap).

:class:`~torchrl_htse.modules.PopulationModule` runs N agents' copies of one network. When that
network is a chain of ``nn.Linear`` layers and elementwise modules (the MLPs, critics and z-aligned
policies here), agent ``i``'s layer ``x @ W_i.T + b_i`` for all agents at once is one
:func:`torch.baddbmm` over the stacked ``W`` ``[N, out, in]``: the same numbers as a
:func:`torch.vmap` call, without vmap's and ``to_module``'s per-call cost (most of the time of a
small network's call). :func:`compile_stacked` turns such a network into a :class:`StackedPlan`;
any other network gets ``None`` and keeps the vmapped call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, ValueOperator

from torchrl_htse.modules._z_actor import _FixedZNet, _ZConditionedNet

__all__ = ["StackedPlan", "compile_stacked"]

#: Parameter-free modules that act on each feature vector alone (elementwise, or along the last
#: dimension), so they give the same result on ``[N, M, F]`` as per agent on ``[M, F]``.
_ROWWISE: tuple[type[nn.Module], ...] = (
    nn.Identity, nn.Tanh, nn.ReLU, nn.ReLU6, nn.LeakyReLU, nn.ELU, nn.SELU, nn.CELU, nn.GELU, nn.SiLU,
    nn.Mish, nn.Sigmoid, nn.Softplus, nn.Softsign, nn.Hardtanh, nn.Tanhshrink, NormalParamExtractor,
)  # fmt: skip

Inputs = tuple[torch.Tensor, ...]
Params = dict[str, torch.Tensor]


class _Linear:
    """``x @ W_i.T + b_i`` for every agent ``i``: one ``baddbmm`` over the stacked ``W`` ``[N, out, in]``."""

    def __init__(self, prefix: str, has_bias: bool) -> None:
        self.weight, self.bias = f"{prefix}weight", f"{prefix}bias" if has_bias else None

    def __call__(self, params: Params, inputs: Inputs) -> Inputs:
        (x,) = inputs
        weight = params[self.weight].transpose(-1, -2)
        if self.bias is None:
            return (torch.bmm(x, weight),)
        return (torch.baddbmm(params[self.bias].unsqueeze(-2), x, weight),)


class _Rowwise:
    """A parameter-free module that acts on each feature vector alone, called on all agents at once."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module

    def __call__(self, params: Params, inputs: Inputs) -> Inputs:
        out = self.module(*inputs)
        return out if isinstance(out, tuple) else (out,)


class _Chain:
    """Steps one after another (``nn.Sequential``); torchrl's ``MLP`` first concatenates several inputs."""

    def __init__(self, steps: Sequence[Callable[[Params, Inputs], Inputs]], *, concat_inputs: bool) -> None:
        self.steps, self.concat_inputs = list(steps), concat_inputs

    def __call__(self, params: Params, inputs: Inputs) -> Inputs:
        if self.concat_inputs and len(inputs) > 1:
            inputs = (torch.cat(inputs, -1),)
        for step in self.steps:
            inputs = step(params, inputs)
        return inputs


class _FixedZ:
    """A fixed-z network: each agent's buffer ``z`` ``[N, d]`` joins its observations ``[N, M, F]``."""

    def __init__(self, net: _Chain, z_key: str) -> None:
        self.net, self.z_key = net, z_key

    def __call__(self, params: Params, inputs: Inputs) -> Inputs:
        (observation,) = inputs
        z = params[self.z_key].unsqueeze(-2).expand(*observation.shape[:-1], -1)
        return self.net(params, (observation, z))


_Op = _Linear | _Rowwise | _Chain | _FixedZ


def _compile(module: nn.Module, prefix: str) -> _Op | None:
    """The plan of ``module`` whose parameters are named ``prefix + name``, or None if unsupported."""
    if type(module) is nn.Linear:
        return _Linear(prefix, module.bias is not None)
    if isinstance(module, _ROWWISE):
        has_state = any(True for _ in module.parameters()) or any(True for _ in module.buffers())
        return None if has_state else _Rowwise(module)
    if isinstance(module, _FixedZNet):
        net = _compile(module.net, f"{prefix}net.")
        return None if net is None else _FixedZ(net, f"{prefix}z")
    if isinstance(module, _ZConditionedNet):
        parts = [_compile(module.mlp, f"{prefix}mlp."), _compile(module.extractor, f"{prefix}extractor.")]
        return None if None in parts else _Chain(parts, concat_inputs=False)
    if type(module) in (nn.Sequential, MLP):
        if isinstance(module, MLP) and module._reshape_out:
            return None
        ops = [_compile(child, f"{prefix}{name}.") for name, child in module.named_children()]
        return None if None in ops else _Chain(ops, concat_inputs=isinstance(module, MLP))
    return None


class StackedPlan:
    """A TensorDict module's network run for N agents as batched matrix products.

    Built by :func:`compile_stacked`. :meth:`__call__` takes the stacked parameters (a
    tensordict of batch size ``[N]``, as :attr:`PopulationModule.params`) and one tensor per in_key
    shaped ``[N, M, F]``, and returns one tensor per out_key shaped ``[N, M, F']``.
    """

    def __init__(self, op: _Op, keys: Sequence[tuple[str, ...]]) -> None:
        self._op = op
        self._keys = [(".".join(key), key) for key in keys]

    def __call__(self, params: TensorDictBase, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Outputs of all agents: ``params`` stacked ``[N, ...]``, ``inputs`` ``[N, M, F]`` each."""
        named = {name: params.get(key) for name, key in self._keys}
        return self._op(named, tuple(inputs))


def compile_stacked(module: nn.Module, params: TensorDictBase) -> StackedPlan | None:
    """The batched plan of a single-agent TensorDict module, or None if it is not a supported chain.

    Supported: a :class:`~tensordict.nn.TensorDictModule` (e.g. a
    :class:`~torchrl.modules.ValueOperator`) around ``nn.Sequential`` / torchrl ``MLP`` chains of
    ``nn.Linear`` layers and parameter-free elementwise modules (activations,
    :class:`~tensordict.nn.NormalParamExtractor`), and the fixed-z networks of
    :meth:`~torchrl_htse.modules.ZConditionedActor.clone_with_fixed_z`.

    Args:
        module: the template module (one agent).
        params: its agents' stacked parameters and buffers (``TensorDict.from_modules``).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> nets = [TensorDictModule(nn.Sequential(nn.Linear(3, 4), nn.Tanh()), ["x"], ["y"]) for _ in range(2)]
        >>> plan = compile_stacked(nets[0], TensorDict.from_modules(*nets))
        >>> plan(TensorDict.from_modules(*nets), torch.randn(2, 5, 3))[0].shape
        torch.Size([2, 5, 4])
        >>> compile_stacked(TensorDictModule(nn.LSTM(3, 4), ["x"], ["y"]), TensorDict.from_module(nn.LSTM(3, 4)))
    """
    if type(module) not in (TensorDictModule, ValueOperator):
        return None
    op = _compile(module.module, "module.")
    if op is None:
        return None
    keys = list(params.keys(include_nested=True, leaves_only=True))
    return StackedPlan(op, keys)
