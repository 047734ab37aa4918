"""Running a study: keep the backend busy, retry failed runs from their checkpoints, report every run."""

from __future__ import annotations

import sys
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from tqdm import tqdm

from ._backends import Backend, LocalBackend
from ._execute import Attempt
from ._spec import RunSpec, Study, find_run


@dataclass(frozen=True)
class RunResult:
    """How one run of a study ended.

    ``status`` is ``"finished"`` (ran to its summary in this study), ``"skipped"`` (had finished before) or
    ``"failed"`` (after ``attempts`` tries; ``errors`` holds each try's error).
    """

    spec: RunSpec
    status: Literal["finished", "skipped", "failed"]
    run_dir: Path | None
    attempts: int
    errors: tuple[str, ...]
    wall_time_s: float


@dataclass(frozen=True)
class StudyReport:
    """Every run's :class:`RunResult`, in the study's order, what the study ran on (``backend``: the
    backend's description) and the most runs that ran at once."""

    results: tuple[RunResult, ...]
    backend: dict
    wall_time_s: float
    most_at_once: int

    @property
    def failed(self) -> list[RunResult]:
        return [r for r in self.results if r.status == "failed"]


def _reason(error: BaseException) -> str:
    """The error in one line: its last non-empty line (a recipe's own error) after its first."""
    lines = [line for line in str(error).splitlines() if line.strip()] or [type(error).__name__]
    head = lines[0] if len(lines[0]) < 200 else lines[0][:200] + "..."
    return head if len(lines) == 1 else f"{head} ... {lines[-1].strip()[:200]}"


def run_study(
    study: Study, backend: Backend | None = None, *, retries: int = 2, progress: bool = True
) -> StudyReport:
    """Run every run of ``study`` that has not finished; one that fails is retried from its checkpoint.

    Prints one line per run as it starts, finishes or fails (with the time of day and its duration), and
    shows a bar of finished runs on stderr.

    Args:
        study: the runs.
        backend: where they run (default: ``LocalBackend()``, one at a time).

    Keyword Args:
        retries: how many times a failed run is tried again (resumed from its last checkpoint where it has
            one) before it is reported as failed; the other runs go on either way.
        progress: show the bar.

    Returns:
        The :class:`StudyReport`; a failed run is in ``report.failed``, not raised.

    Raises:
        ValueError: if ``retries`` is negative, ``backend`` is not a :class:`Backend`, or existing runs were made
            with other settings (:meth:`Study.check`).
    """
    if not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be a non-negative integer, got {retries!r}")
    study.check()
    backend = backend if backend is not None else LocalBackend()
    missing = [
        m for m in ("__enter__", "__exit__", "capacity", "submit", "describe") if not hasattr(backend, m)
    ]
    if missing:
        raise ValueError(
            f"backend must be a Backend (LocalBackend, RayBackend or one with {', '.join(missing)}), "
            f"got {type(backend).__name__}"
        )
    started = time.perf_counter()
    results: dict[str, RunResult] = {}  # by run name
    errors: dict[str, list[str]] = {spec.name: [] for spec in study.runs}
    todo: deque[RunSpec] = deque()

    def say(line: str) -> None:
        tqdm.write(f"{time.strftime('%H:%M:%S')}  {line}", file=sys.stdout)
        sys.stdout.flush()

    for spec in study.runs:
        run = spec.finished()
        if run is not None:
            say(f"{spec.name}: done already ({run.name})")
            results[spec.name] = RunResult(spec, "skipped", run, 0, (), 0.0)
        else:
            todo.append(spec)
    bar = tqdm(total=len(study.runs), initial=len(results), unit="run", file=sys.stderr, disable=not progress)
    running: dict[Future[Attempt], tuple[RunSpec, float]] = {}
    most_at_once = 0
    with backend:
        while todo or running:
            while todo and len(running) < backend.capacity():
                spec = todo.popleft()
                attempt = len(errors[spec.name]) + 1
                spec.folder.mkdir(parents=True, exist_ok=True)
                how = "resuming" if find_run(spec.folder) is not None else "running"
                say(
                    f"{spec.name}: {how} {spec.script.name}"
                    + (f" (attempt {attempt})" if attempt > 1 else "")
                )
                running[backend.submit(spec, study.root, study.python, attempt)] = (spec, time.perf_counter())
            most_at_once = max(most_at_once, len(running))
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                spec, since = running.pop(future)
                try:
                    outcome = future.result()
                except Exception as error:
                    errors[spec.name].append(str(error))
                    tries = len(errors[spec.name])
                    if tries <= retries:
                        say(
                            f"{spec.name}: failed after {time.perf_counter() - since:.0f} s ({_reason(error)}); "
                            f"retrying from its checkpoint ({tries}/{retries})"
                        )
                        todo.append(spec)
                        continue
                    say(f"{spec.name}: FAILED after {tries} attempts ({_reason(error)})")
                    results[spec.name] = RunResult(
                        spec, "failed", find_run(spec.folder), tries, tuple(errors[spec.name]), 0.0
                    )
                else:
                    status = "skipped" if outcome.skipped else "finished"
                    say(f"{spec.name}: {status} in {outcome.wall_time_s:.0f} s on {outcome.host}")
                    results[spec.name] = RunResult(
                        spec,
                        status,
                        outcome.run_dir,
                        len(errors[spec.name]) + 1,
                        tuple(errors[spec.name]),
                        outcome.wall_time_s,
                    )
                bar.update(1)
                bar.set_postfix_str(
                    f"{len(running)} running, {sum(r.status == 'failed' for r in results.values())} failed"
                )
        description = backend.describe()
    bar.close()
    report = StudyReport(
        tuple(results[s.name] for s in study.runs), description, time.perf_counter() - started, most_at_once
    )
    finished = sum(r.status != "failed" for r in report.results)
    say(
        f"study: {finished}/{len(report.results)} runs done, {len(report.failed)} failed, {report.wall_time_s:.0f} s"
    )
    return report
