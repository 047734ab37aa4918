"""Runs per hour of a small fixed study: one at a time, ``--jobs 2``, and on a local Ray cluster.

The study is four tiny DvD-PPO runs on POINT (seeds 0-3, the budget of ``tests/benchmarks/test_compare.py``), each
in a fresh folder, run by :func:`torchrl_htse.study.run_study` on each backend; the Ray cluster
(``num_cpus=2``, one CPU per run) is started for the measurement and its start-up is timed apart. The
machinery's own cost per run is measured with empty runs (a script that does nothing): subprocess and
thread, or subprocess and Ray task, round trip included.

    python benchmarks/study_throughput.py
    python benchmarks/study_throughput.py --runs 8 --empty-runs 40

Writes ``benchmarks/results/study_throughput.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_results

from torchrl_htse.study import Backend, LocalBackend, RayBackend, RunSpec, Study, run_study

ROOT = Path(__file__).resolve().parents[1]
TINY = (
    "--env", "point", "--num-agents", "4", "--envs-per-agent", "2", "--steps-per-iteration", "40",
    "--iterations", "2", "--eval-interval", "1", "--checkpoint-interval", "2",
)  # fmt: skip


def measure(backend: Backend, specs: list[RunSpec]) -> dict[str, Any]:
    """Run ``specs`` on ``backend`` (its lines swallowed); wall time, runs per hour, each run's own time."""
    with contextlib.redirect_stdout(io.StringIO()):
        report = run_study(Study(specs, root=ROOT), backend, retries=0, progress=False)
    if report.failed:
        raise RuntimeError(f"runs failed: {[r.errors[-1] for r in report.failed]}")
    return {
        "wall_time_s": report.wall_time_s,
        "runs_per_hour": 3600 * len(specs) / report.wall_time_s,
        "run_time_s": statistics.fmean(r.wall_time_s for r in report.results),
        "at_once": report.most_at_once,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4, help="tiny DvD-PPO runs in the study (default: 4)")
    parser.add_argument("--empty-runs", type=int, default=20, help="empty runs per backend (default: 20)")
    args = parser.parse_args(argv)
    cpus = 2
    scratch = Path(tempfile.mkdtemp(prefix="study_throughput_"))
    empty = scratch / "empty.py"
    empty.write_text("")

    def tiny(name: str) -> list[RunSpec]:
        return [
            RunSpec(
                f"seed {s}",
                ROOT / "recipes" / "dvd_ppo.py",
                scratch / name / f"seed{s}",
                args=(*TINY, "--seed", str(s)),
            )
            for s in range(args.runs)
        ]

    def nothing(name: str) -> list[RunSpec]:
        return [RunSpec(f"empty {i}", empty, scratch / name / f"empty{i}") for i in range(args.empty_runs)]

    rows = []
    for label, make in (("sequential", lambda: LocalBackend(1)), ("--jobs 2", lambda: LocalBackend(2))):
        rows.append({"backend": label, **measure(make(), tiny(label)), "empty_run_s": None})
        rows[-1]["empty_run_s"] = (
            measure(make(), nothing(label))["wall_time_s"] / args.empty_runs * rows[-1]["at_once"]
        )
    import ray

    started = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    start_up = time.perf_counter() - started
    try:
        label = f"ray local, num_cpus={cpus}, 1 CPU per run"
        row = {"backend": label, **measure(RayBackend(num_cpus=1), tiny("ray")), "cluster_start_s": start_up}
        row["empty_run_s"] = (
            measure(RayBackend(num_cpus=1), nothing("ray"))["wall_time_s"] / args.empty_runs * row["at_once"]
        )
        rows.append(row)
    finally:
        ray.shutdown()
    print(
        f"| backend | {args.runs} runs (s) | runs/hour | one run's own time (s) | empty run (s, per slot) |"
    )
    print("|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['backend']} | {row['wall_time_s']:.1f} | {row['runs_per_hour']:.0f} | {row['run_time_s']:.1f} "
            f"| {row['empty_run_s']:.3f} |"
        )
    print(f"Ray cluster start: {start_up:.1f} s (not in the study's time)")
    write_results(
        ROOT / "benchmarks" / "results" / "study_throughput.json",
        "study_throughput",
        rows,
        study=f"{args.runs} tiny DvD-PPO runs on POINT: " + " ".join(TINY),
        empty_runs=args.empty_runs,
        cpus=os.cpu_count(),
        note="empty_run_s: wall time of the empty runs / their number * runs at once: the machinery's cost "
        "per run in one slot (process start of an empty python, thread or Ray task, bookkeeping)",
    )


if __name__ == "__main__":
    main()
