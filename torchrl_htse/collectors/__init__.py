"""Population collection: N agents' policies run as one batched call per environment step.

* :class:`PopulationCollector`: a TorchRL collector for N agents on an ``[N, E]`` environment batch,
  yielding ``[N, E, T]`` batches, with per-agent replace/read/reset and deterministic evaluation.
* :func:`as_population_env`: lays a flat ``[N * E]`` environment batch out as ``[N, E]``.

The stacked agents themselves are :class:`~torchrl_htse.modules.PopulationModule` and
:func:`~torchrl_htse.modules.make_population_actor`.
"""

from __future__ import annotations

from ._collector import PopulationCollector
from ._env import as_population_env

__all__ = ["PopulationCollector", "as_population_env"]
