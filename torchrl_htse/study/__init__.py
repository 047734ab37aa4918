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
flags ``--jobs``, ``--ray [ADDRESS]``, ``--num-cpus`` and ``--retries``. This package imports nothing else
of ours (and Ray only when a :class:`RayBackend` starts), so a Ray worker needs only the repository.
"""

from ._backends import Backend, LocalBackend, RayBackend
from ._cli import add_study_arguments, backend_from_args
from ._execute import WALL_TIME, Attempt, RunFailed, run_attempt
from ._run import RunResult, StudyReport, run_study
from ._spec import RunSpec, Study, find_run

__all__ = [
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
    "find_run",
    "run_attempt",
    "run_study",
]
