"""Population collection: N agents' policies run as one batched call per environment step.

* :class:`PopulationCollector`: a TorchRL collector for N agents on an ``[N, E]`` environment batch,
  yielding ``[N, E, T]`` batches, with per-agent replace/read/reset and deterministic evaluation.
* :class:`PopulationModule`: N stacked copies of a deterministic TensorDict module (the network
  that outputs ``loc``/``scale``, or a critic), vmapped over the leading agent dimension.
* :func:`make_population_actor`: a sampling actor for the whole population around those networks.
* :func:`as_population_env`: lays a flat ``[N * E]`` environment batch out as ``[N, E]``.
"""

from __future__ import annotations

from ._collector import PopulationCollector
from ._env import as_population_env
from ._module import PopulationModule, make_population_actor

__all__ = ["PopulationCollector", "PopulationModule", "as_population_env", "make_population_actor"]
