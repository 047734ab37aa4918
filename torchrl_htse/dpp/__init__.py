"""DPP selection: fast greedy MAP inference, the HTSE quality-diversity kernel, and TorchRL pieces.

Choosing ``k`` items of a candidate set that are both good and different from one another is the
selection step of HTSE (paper Eq. 6-9), and it is useful well beyond it: a diverse subset of a
population, of a replay-buffer batch, of candidate plans. This package depends only on torch,
tensordict, torchrl and NumPy (the single-kernel CPU path of :func:`greedy_map` runs in NumPy on the
kernel's memory).

- :func:`greedy_map`: fast greedy MAP for any PSD kernel (Chen et al., 2018), batched.
- :func:`quality_diversity_kernel`, :func:`quality_diversity_log_det`, :func:`theta_to_beta`,
  :func:`scale_quality`: the kernel ``L' = Diag(exp(beta r)) S Diag(exp(beta r))`` and its log-det.
- :func:`select`: exactly ``k`` candidates from qualities and embeddings.
- :class:`DPPSelect`: a TensorDict module that marks the chosen candidates.
- :class:`DPPSubsample`: a TorchRL transform that keeps the chosen candidates of each sampled batch.
- :class:`DPPSampler`: a TorchRL replay-buffer sampler whose batches are DPP picks from a uniform pool;
  :class:`TensorPrioritizedSampler`, TorchRL's prioritized sampler without its C++ trees (the baseline).
"""

from __future__ import annotations

from torchrl_htse.dpp._greedy import greedy_map
from torchrl_htse.dpp._kernel import (
    QualityScale,
    quality_diversity_kernel,
    quality_diversity_log_det,
    scale_quality,
    theta_to_beta,
)
from torchrl_htse.dpp._modules import DPPSelect, DPPSubsample
from torchrl_htse.dpp._replay import DPPSampler, TensorPrioritizedSampler
from torchrl_htse.dpp._select import SelectResult, select

__all__ = [
    "DPPSampler",
    "DPPSelect",
    "DPPSubsample",
    "QualityScale",
    "SelectResult",
    "TensorPrioritizedSampler",
    "greedy_map",
    "quality_diversity_kernel",
    "quality_diversity_log_det",
    "scale_quality",
    "select",
    "theta_to_beta",
]
