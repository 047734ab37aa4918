"""TorchRL's TanhNormal on plain tensors: sampling and log-probabilities without a distribution object.

Building a :class:`~torchrl.modules.TanhNormal` costs more than sampling from it at the batch sizes of a
population step. :class:`TanhNormalMath` does what the distribution does, in the same operations and
the same order (same draws from the random generator, same float results): the bounded location,
``tanh`` of a Gaussian sample clamped at float resolution, the affine map onto a box other than
``[-1, 1]``, and the log-probability of an action recomputed from the action alone (the pre-image
through a clamped ``atanh``), as a PPO loss recomputes it.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

__all__ = ["TanhNormalMath"]

_KWARGS = {"low", "high", "tanh_loc", "upscale", "safe_tanh", "event_dims"}
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


class TanhNormalMath:
    """A TanhNormal with fixed ``distribution_kwargs`` (``low``, ``high``, ``tanh_loc``, ``upscale``).

    Use :meth:`from_kwargs`, which returns None for settings it does not reproduce
    (``safe_tanh=False``, ``event_dims`` other than 1, unknown keywords).
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor, tanh_loc: bool, upscale: float) -> None:
        self.low, self.high, self.tanh_loc, self.upscale = low, high, tanh_loc, upscale
        #: the box is not [-1, 1]: TorchRL adds an affine transform after the tanh
        self.affine = bool((high != 1.0).any() or (low != -1.0).any())

    @classmethod
    def from_kwargs(cls, kwargs: dict | None) -> TanhNormalMath | None:
        """The math of ``TanhNormal(loc, scale, **kwargs)``, or None if these kwargs are not covered."""
        kwargs = kwargs or {}
        if (
            not set(kwargs) <= _KWARGS
            or not kwargs.get("safe_tanh", True)
            or kwargs.get("event_dims", 1) != 1
        ):
            return None
        dtype = torch.get_default_dtype()
        low = torch.as_tensor(kwargs.get("low", -1.0), dtype=dtype)
        high = torch.as_tensor(kwargs.get("high", 1.0), dtype=dtype)
        return cls(low, high, bool(kwargs.get("tanh_loc", False)), kwargs.get("upscale", 5.0))

    def location(self, loc: torch.Tensor) -> torch.Tensor:
        """The Gaussian's location from the network's ``loc`` (``TanhNormal.update``)."""
        if self.tanh_loc:
            loc = (loc / self.upscale).tanh() * self.upscale
            if self.affine:
                loc = loc + (self.high - self.low) / 2 + self.low
        return loc

    def sample(self, location: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """One action per row, drawing the same normal noise as ``TanhNormal.rsample``."""
        eps = torch.empty(location.shape, dtype=location.dtype, device=location.device).normal_()
        return self.squash(location + eps * scale)

    def squash(self, x: torch.Tensor) -> torch.Tensor:
        """The action of the Gaussian value ``x``: TorchRL's safe ``tanh`` (clamped short of the bounds), then
        the box; ``squash(location)`` is ``TanhNormal.deterministic_sample``."""
        lim = 1.0 - torch.finfo(x.dtype).resolution
        action = x.tanh().clamp(-lim, lim)
        if self.affine:
            action = (self.high + self.low) / 2 + (self.high - self.low) / 2 * action
        return action

    def pre_image(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Gaussian value behind each action and minus the log-det of the transforms, ``[..., A]`` and ``[...]``.

        ``log_prob(action) = neg_log_det + Normal(location, scale).log_prob(pre_image).sum(-1)``; neither
        part depends on the location or scale.
        """
        lim = 1.0 - torch.finfo(action.dtype).resolution
        y = action
        if self.affine:
            half = (self.high - self.low) / 2
            y = (y - (self.high + self.low) / 2) / half
        x = y.clamp(-lim, lim).atanh()
        log_det = 2.0 * (math.log(2.0) - x - F.softplus(-2.0 * x))
        if self.affine:
            log_det = log_det + half.abs().log()
        return x, 0.0 - log_det.sum(-1)

    @staticmethod
    def log_prob(
        location: torch.Tensor, scale: torch.Tensor, pre_image: torch.Tensor, neg_log_det: torch.Tensor
    ) -> torch.Tensor:
        """``TanhNormal.log_prob`` of the actions whose :meth:`pre_image` parts are given (last dim summed)."""
        base = -((pre_image - location) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
        return neg_log_det + base.sum(-1)
