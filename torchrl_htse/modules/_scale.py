"""An action-noise ceiling: TensorDict's ``NormalParamExtractor`` with the scale bounded above, smoothly."""

from __future__ import annotations

import torch
from tensordict.nn import NormalParamExtractor

__all__ = ["CappedNormalParamExtractor", "capped_scale", "normal_param_extractor"]


def capped_scale(scale: torch.Tensor, max_scale: float) -> torch.Tensor:
    """``max_scale * tanh(scale / max_scale)``: about ``scale`` well below the ceiling, never above it.

    Examples:
        >>> [round(v, 2) for v in capped_scale(torch.tensor([0.1, 1.0, 10.0]), 1.5).tolist()]
        [0.1, 0.87, 1.5]
    """
    return max_scale * torch.tanh(scale / max_scale)


class CappedNormalParamExtractor(NormalParamExtractor):
    """:class:`~tensordict.nn.NormalParamExtractor` whose scale stays below ``max_scale``.

    PPO with a tanh-squashed Gaussian can grow the (pre-tanh) scale without bound when the reward is
    flat around the agent (stuck at a wall): at a scale of 20 the sampled actions are close to random
    signs, so the agent's training rollouts stop following its deterministic route, and what the route
    earned is no longer in the data. A ceiling, as SAC clamps its log-std, keeps the samples near the
    route. The parent's scale ``s`` becomes ``max_scale * tanh(s / max_scale)``: about ``s`` well below the
    ceiling, never above it, and with a gradient that fades only far above it (a hard clamp would freeze
    an agent's scale the moment it reached the ceiling).

    Args:
        max_scale: the largest scale (pre-tanh standard deviation), > 0.

    Keyword Args:
        scale_mapping, scale_lb: as :class:`~tensordict.nn.NormalParamExtractor`.

    Examples:
        >>> extractor = CappedNormalParamExtractor(2.0)
        >>> loc, scale = extractor(torch.tensor([0.0, 0.0, 0.0, 0.5, -3.0, 10.0]))  # loc | raw scale
        >>> [round(s, 2) for s in scale.tolist()]  # the parent's biased softplus: [1.3, 0.09, 10.54]
        [1.17, 0.09, 2.0]
    """

    def __init__(
        self, max_scale: float, *, scale_mapping: str = "biased_softplus_1.0", scale_lb: float = 1e-4
    ):
        if isinstance(max_scale, bool) or not isinstance(max_scale, (int, float)) or not max_scale > scale_lb:
            raise ValueError(f"max_scale must be a number > scale_lb = {scale_lb}, got {max_scale!r}")
        super().__init__(scale_mapping=scale_mapping, scale_lb=scale_lb)
        self.max_scale = float(max_scale)

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        loc, scale, *others = super().forward(*tensors)
        return (loc, capped_scale(scale, self.max_scale), *others)

    def extra_repr(self) -> str:
        return f"max_scale={self.max_scale}"


def normal_param_extractor(max_scale: float | None = None) -> NormalParamExtractor:
    """The ``(loc, scale)`` head of every policy here: TensorDict's extractor, capped where ``max_scale`` is given.

    Examples:
        >>> type(normal_param_extractor()).__name__, normal_param_extractor(2.0).max_scale
        ('NormalParamExtractor', 2.0)
    """
    return NormalParamExtractor() if max_scale is None else CappedNormalParamExtractor(max_scale)
