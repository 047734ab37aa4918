"""Comparisons of HTSE with DvD-PPO and QD-PPO: reading their runs, their statistics, tables and pages.

A comparison runs every method's recipe over the same seeds with the same population budget
(:data:`SHARED_FIELDS`; ``benchmarks/compare.py`` runs it as a :mod:`torchrl_htse.study`), one folder per
run under ``<out_dir>/runs/<method>/seed<s>/``. This package reads those runs back and says what they show:

* :func:`comparison_specs`: its runs, for :func:`torchrl_htse.study.run_study`;
* :func:`load_comparison`: every finished run, ``{method: {seed: run}}`` (:func:`load_run` reads one);
* :func:`comparison_rows`: per method, each final metric's mean and 95% bootstrap interval over seeds;
  :func:`archive_rows`: the same of each run's archive of every policy it evaluated (MAP-Elites' too);
  :func:`significance_rows`: HTSE against each baseline, with an exact permutation test
  (the statistics themselves are :mod:`torchrl_htse.study`'s);
* :func:`comparison_markdown`: the comparison's ``table.md``; :func:`comparison_section`,
  :func:`significance_sentences` and :func:`front_page_table`: a results page made from its files;
* :func:`tuning_specs`, :func:`pick_cell` / :func:`choice_table`: equal tuning, each method's best cell of
  the same sweep (a method without the PPO methods' fields, MAP-Elites, of its own knob: :data:`OWN_GRIDS`);
* :func:`ablation_specs`, :func:`ablation_markdown`: HTSE against itself with one piece replaced
  (:data:`ABLATIONS`), run and read like a comparison.

    >>> from torchrl_htse.comparison import comparison_rows, significance_rows
    >>> run = lambda rate: {"summary": {"final": {"success_rate": rate}}, "config": {},
    ...                     "wall_time_s": 1.0, "process_wall_time": True, "ppo_frames": 10, "data_frames": 0}
    >>> results = {"HTSE": {s: run(0.6 + s / 10) for s in range(5)}, "QD-PPO": {s: run(0.1) for s in range(5)}}
    >>> [round(row["success_rate"]["mean"], 2) for row in comparison_rows(results)]
    [0.8, 0.1]
    >>> round(significance_rows(results)[0]["p_value"], 4)  # the most extreme of 252 splits: 2 / 252
    0.0079
"""

from ._ablations import ABLATION_SEEDS, ABLATIONS, ablation_markdown, ablation_specs
from ._archives import (
    ARCHIVE_METRICS,
    ELITES_FILE,
    archive_points,
    archive_rows,
    archive_value,
    run_archive_grid,
)
from ._page import (
    FIGURES,
    FRONT_COLUMNS,
    METRIC_NAMES,
    comparison_section,
    front_page_table,
    significance_sentences,
)
from ._runs import (
    ARCHIVE_METHODS,
    HTSE_FIELDS,
    HTSE_METHODS,
    METHOD_SETTINGS,
    METHODS,
    RECIPES,
    SHARED_FIELDS,
    TASK_OPTIONS,
    budget_flags,
    comparison_specs,
    default_methods,
    htse_budget,
    load_comparison,
    load_method,
    load_run,
    recipe_specs,
    run_commits,
    seed_dir,
    trained_population,
)
from ._tables import (
    TABLE_METRICS,
    TESTED_METRICS,
    archive_table,
    comparison_json_rows,
    comparison_markdown,
    comparison_rows,
    comparison_table,
    format_interval,
    markdown_cell,
    population_runs,
    route_seed_counts,
    routes_table,
    significance_rows,
    significance_table,
    successful_routes,
)
from ._tuning import (
    OWN_GRIDS,
    PICK_ORDER,
    TUNING_PREFIX,
    TUNING_SEEDS,
    choice_table,
    pick_cell,
    tuned_methods,
    tuning_budget,
    tuning_dir,
    tuning_specs,
)

__all__ = [
    "ABLATIONS",
    "ABLATION_SEEDS",
    "ARCHIVE_METHODS",
    "ARCHIVE_METRICS",
    "ELITES_FILE",
    "FIGURES",
    "FRONT_COLUMNS",
    "HTSE_FIELDS",
    "HTSE_METHODS",
    "METHODS",
    "METHOD_SETTINGS",
    "METRIC_NAMES",
    "OWN_GRIDS",
    "PICK_ORDER",
    "RECIPES",
    "SHARED_FIELDS",
    "TABLE_METRICS",
    "TASK_OPTIONS",
    "TESTED_METRICS",
    "TUNING_PREFIX",
    "TUNING_SEEDS",
    "ablation_markdown",
    "ablation_specs",
    "archive_points",
    "archive_rows",
    "archive_table",
    "archive_value",
    "budget_flags",
    "choice_table",
    "comparison_json_rows",
    "comparison_markdown",
    "comparison_rows",
    "comparison_section",
    "comparison_specs",
    "comparison_table",
    "default_methods",
    "format_interval",
    "front_page_table",
    "htse_budget",
    "load_comparison",
    "load_method",
    "load_run",
    "markdown_cell",
    "pick_cell",
    "population_runs",
    "recipe_specs",
    "route_seed_counts",
    "routes_table",
    "run_archive_grid",
    "run_commits",
    "seed_dir",
    "significance_rows",
    "significance_sentences",
    "significance_table",
    "successful_routes",
    "trained_population",
    "tuned_methods",
    "tuning_budget",
    "tuning_dir",
    "tuning_specs",
]
