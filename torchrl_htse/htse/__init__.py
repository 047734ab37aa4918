"""HTSE, hierarchical trajectory-space exploration (paper Sec. III): the method's own pieces.

* :class:`MetaController` (Fig. 2): initialises agents from sampled ``z``, keeps ``K`` by DPP over (return,
  trajectory embedding) every ``M`` iterations (Eq. (6)-(9)) and mutates the rest;
  :func:`trajectory_embedding` and :func:`evaluation_states`, how an agent's trajectory is embedded;
  :class:`SelectionEvent`, one selection as recorded; :func:`selection_due`, the schedule;
  :func:`choose_kept` and :data:`SELECTION_RULES`, the DPP and the ablations' rules in its place.
* :class:`HTSEConfig`: the method's settings on top of the population's.
* The stages of a run: :func:`collect_trajectory_dataset` (the novelty-seeking data policy),
  :func:`fit_embedding_model` (Eq. (5)), :func:`trajectory_embedding_stage` (both, once per run), and
  :func:`make_meta_controller` (the controller from the config).
"""

from __future__ import annotations

from ._config import DATA_POLICIES, HTSEConfig
from ._meta_controller import (
    SELECTION_RULES,
    MetaController,
    SelectionEvent,
    choose_kept,
    evaluation_states,
    selection_due,
    trajectory_embedding,
)
from ._stages import (
    collect_trajectory_dataset,
    fit_embedding_model,
    make_meta_controller,
    trajectory_embedding_stage,
)

__all__ = [
    "DATA_POLICIES",
    "SELECTION_RULES",
    "HTSEConfig",
    "MetaController",
    "SelectionEvent",
    "choose_kept",
    "collect_trajectory_dataset",
    "evaluation_states",
    "fit_embedding_model",
    "make_meta_controller",
    "selection_due",
    "trajectory_embedding",
    "trajectory_embedding_stage",
]
