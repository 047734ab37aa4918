"""What the population recipes share: configs, factories, evaluation, the run directory and HTSE's stages.

* :class:`PopulationConfig`, :class:`HTSEConfig`: dataclass configs with the paper's defaults.
* :func:`make_task_env`, :func:`make_population`, :class:`Population`: task envs and a PPO population.
* :func:`evaluate_population`, :class:`Evaluation`: deterministic evaluation and its metrics.
* :class:`RecipeRun`: run directory, CSV/wandb logging, progress bar, atomic checkpoints, resume.
* :class:`PopulationReport`: evaluation rows, selection records, figures and summary.
* :func:`collect_trajectory_dataset`, :func:`fit_embedding_model`: HTSE's first two stages.
"""

from __future__ import annotations

from ._config import TASKS, HTSEConfig, PopulationConfig, config_from_dict
from ._evaluation import Evaluation, evaluate_population, grade_rollout
from ._factories import Population, make_critics, make_population, make_task_env
from ._htse import collect_trajectory_dataset, fit_embedding_model, trajectory_embedding_stage
from ._report import PopulationReport
from ._run import RecipeRun, rng_state, seed_everything, set_rng_state

__all__ = [
    "TASKS",
    "Evaluation",
    "HTSEConfig",
    "Population",
    "PopulationConfig",
    "PopulationReport",
    "RecipeRun",
    "collect_trajectory_dataset",
    "config_from_dict",
    "evaluate_population",
    "fit_embedding_model",
    "grade_rollout",
    "make_critics",
    "make_population",
    "make_task_env",
    "rng_state",
    "seed_everything",
    "set_rng_state",
    "trajectory_embedding_stage",
]
