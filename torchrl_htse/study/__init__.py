"""Studies: many recipe runs (a comparison, a sweep), run one at a time, a few at a time, or on a Ray cluster.

A :class:`Study` is a list of :class:`RunSpec` (a recipe script, its flags and the folder its run directory
goes in) and :func:`run_study` runs it on a backend: :class:`LocalBackend` (subprocesses, ``jobs`` at a
time) or :class:`RayBackend` (each run a Ray task with ``num_cpus`` CPUs, on a running cluster or a local
one). Whatever the backend, each run leaves the same folder:

    <folder>/<recipe>-<time>/   the recipe's run directory
    <folder>/log.txt            its stdout and stderr, every attempt
    <folder>/wall_time.json     the recipe's process wall time, summed over attempts

A run whose ``summary.json`` exists is skipped, one without it is resumed from its last checkpoint
(``--resume``), and a failed one is retried from its checkpoint up to ``retries`` times, then reported as
failed while the others go on. :func:`add_study_arguments` / :func:`backend_from_args` give a script the
flags ``--jobs``, ``--ray [ADDRESS]``, ``--num-cpus`` and ``--retries``.

A sweep is a study over a grid of config fields: :func:`parse_grid`, :func:`sweep_specs` for its runs,
:func:`sweep_rows` / :func:`sweep_table` for each cell's final metrics over seeds. Over the seeds of a study,
:func:`bootstrap_mean_interval` and :func:`bootstrap_median_interval` (percentile bootstrap, resampling
seeds) and :func:`permutation_test` (exact on small samples) are seeded, so a table regenerates the same.

This package imports nothing else of ours (and Ray only when a :class:`RayBackend` starts), so a Ray
worker needs only the repository.
"""

from ._backends import Backend, LocalBackend, RayBackend
from ._cli import add_study_arguments, backend_from_args
from ._execute import WALL_TIME, Attempt, RunFailed, run_attempt
from ._run import RunResult, StudyReport, run_study
from ._spec import ABSENT, RunSpec, Study, find_run
from ._statistics import (
    BOOTSTRAP_SAMPLES,
    PERMUTATION_SAMPLES,
    bootstrap_mean_interval,
    bootstrap_median_interval,
    mean_std,
    permutation_test,
)
from ._sweep import (
    RESERVED_FIELDS,
    cell_name,
    check_grid_fields,
    grid_cells,
    parse_grid,
    parse_grid_value,
    sweep_commits,
    sweep_rows,
    sweep_specs,
    sweep_table,
)

__all__ = [
    "ABSENT",
    "BOOTSTRAP_SAMPLES",
    "PERMUTATION_SAMPLES",
    "RESERVED_FIELDS",
    "WALL_TIME",
    "Attempt",
    "Backend",
    "LocalBackend",
    "RayBackend",
    "RunFailed",
    "RunResult",
    "RunSpec",
    "Study",
    "StudyReport",
    "add_study_arguments",
    "backend_from_args",
    "bootstrap_mean_interval",
    "bootstrap_median_interval",
    "cell_name",
    "check_grid_fields",
    "find_run",
    "grid_cells",
    "mean_std",
    "parse_grid",
    "parse_grid_value",
    "permutation_test",
    "run_attempt",
    "run_study",
    "sweep_commits",
    "sweep_rows",
    "sweep_specs",
    "sweep_table",
]
