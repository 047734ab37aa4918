"""What the population recipes share: configs, factories, evaluation, the run directory and HTSE's stages.

* :class:`PopulationConfig`, :class:`HTSEConfig`: dataclass configs with the paper's defaults.
* :func:`make_task_env`, :func:`make_population`, :class:`Population`: task envs and a PPO population.
* :func:`evaluate_population`, :class:`Evaluation`: deterministic evaluation and its metrics
  (:func:`grade_intersection_rollout`: driving styles, success without collision, collision rate).
* :class:`RecipeRun`: run directory, CSV/wandb logging, progress bar, atomic checkpoints, resume.
* :class:`PopulationReport`: evaluation rows, selection records, figures and summary.
* :func:`collect_trajectory_dataset`, :func:`fit_embedding_model`: HTSE's first two stages;
  :func:`make_meta_controller`: its meta controller from the config.
* Baselines: :func:`make_policy_nets`, :func:`make_baseline_population` (fresh agents, HTSE's PPO);
  DvD-PPO's :class:`DvDConfig`, :func:`make_dvd_population`, :class:`DvDLambda`; QD-PPO's
  :class:`QDConfig`, :func:`make_qd_population`, :class:`ParetoSelection`.
"""

from __future__ import annotations

from ._baselines import BaselinePopulation, make_baseline_population, make_policy_nets, task_dims
from ._config import TASKS, HTSEConfig, PopulationConfig, config_from_dict
from ._dvd import DVD_SELECTION, DvDConfig, DvDLambda, make_dvd_population
from ._evaluation import (
    ARENA_METRICS,
    Evaluation,
    evaluate_population,
    grade_intersection_rollout,
    grade_rollout,
)
from ._factories import (
    INTERSECTION_TASK,
    ONE_SIMULATION_PER_PROCESS,
    Population,
    make_critics,
    make_population,
    make_task_env,
)
from ._htse import (
    collect_trajectory_dataset,
    fit_embedding_model,
    make_meta_controller,
    trajectory_embedding_stage,
)
from ._qd import (
    QD_SELECTION,
    ParetoSelection,
    ParetoSelectionEvent,
    QDConfig,
    draw_halves,
    make_qd_population,
)
from ._report import PopulationReport
from ._run import RecipeRun, rng_state, seed_everything, set_rng_state

__all__ = [
    "ARENA_METRICS",
    "DVD_SELECTION",
    "INTERSECTION_TASK",
    "ONE_SIMULATION_PER_PROCESS",
    "QD_SELECTION",
    "TASKS",
    "BaselinePopulation",
    "DvDConfig",
    "DvDLambda",
    "Evaluation",
    "HTSEConfig",
    "ParetoSelection",
    "ParetoSelectionEvent",
    "Population",
    "PopulationConfig",
    "PopulationReport",
    "QDConfig",
    "RecipeRun",
    "collect_trajectory_dataset",
    "config_from_dict",
    "draw_halves",
    "evaluate_population",
    "fit_embedding_model",
    "grade_intersection_rollout",
    "grade_rollout",
    "make_baseline_population",
    "make_critics",
    "make_dvd_population",
    "make_meta_controller",
    "make_policy_nets",
    "make_population",
    "make_qd_population",
    "make_task_env",
    "rng_state",
    "seed_everything",
    "set_rng_state",
    "task_dims",
    "trajectory_embedding_stage",
]
