"""How the study benchmarks (compare, sweep, equal tuning) run their study and report runs that failed."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from torchrl_htse.study import RunSpec, Study, StudyReport, backend_from_args, run_study


def run_or_exit(make_runs: Callable[[], list[RunSpec]], args: argparse.Namespace, root: Path) -> StudyReport:
    """Run the study of ``make_runs()`` where ``args`` (:func:`~torchrl_htse.study.add_study_arguments`) say;
    a bad setting (a flag, a run made with another budget, a missing Ray cluster) exits with its message."""
    try:
        backend = backend_from_args(args)
        study = Study(make_runs(), root=root)
        return run_study(study, backend, retries=args.retries, progress=not args.no_progress)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None


def exit_on_failed_runs(report: StudyReport, aggregate: Callable[[], object]) -> None:
    """Where runs failed: aggregate the others (if any finished), then exit naming each failed run and its log.

    Raises:
        SystemExit: if any run failed.

    Examples:
        >>> from pathlib import Path
        >>> from types import SimpleNamespace as Run
        >>> failed = Run(spec=Run(name="QD-PPO seed 4", folder=Path("runs/QD-PPO/seed4")))
        >>> report = Run(failed=[failed], results=[failed, Run()])
        >>> exit_on_failed_runs(report, lambda: print("aggregated the finished run"))
        Traceback (most recent call last):
        ...
        SystemExit: 1 run(s) failed, the table has the others: QD-PPO seed 4 (runs/QD-PPO/seed4/log.txt)
        >>> exit_on_failed_runs(Run(failed=[], results=[Run()]), print)  # nothing failed: nothing to do
    """
    if not report.failed:
        return
    if len(report.failed) < len(report.results):
        aggregate()
    raise SystemExit(
        f"{len(report.failed)} run(s) failed, the table has the others: "
        + "; ".join(f"{r.spec.name} ({r.spec.folder / 'log.txt'})" for r in report.failed)
    )
