"""torchrl_htse: quality-diversity reinforcement learning for TorchRL.

HTSE (hierarchical trajectory-space exploration) and its baselines, as TorchRL pieces that compose:
batched environments (:mod:`torchrl_htse.envs`), and the pieces built on them.
"""

from __future__ import annotations

__version__ = "0.1.0.dev0"
