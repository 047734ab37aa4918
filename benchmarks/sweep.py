"""One recipe over a grid of config fields and seeds, as a :mod:`torchrl_htse.study`; a table of each cell.

Every (cell, seed) is one run of the recipe with the cell's fields as flags, in its own folder:

    <out-dir>/runs/<field>=<value>[+<field>=<value>...]/seed<s>/<recipe>-<time>/   (the run directory)
    <out-dir>/runs/<cell>/seed<s>/log.txt                                          (its stdout and stderr)

``sweep.md`` and ``sweep.json`` have, per cell, the mean and std over its finished seeds of every number
in the runs' ``summary.json["final"]``, best cell first by ``--rank-by``. Finished runs are skipped,
interrupted ones resumed and failed ones retried, as in ``benchmarks/compare.py``; flags after ``--`` go
to every run.

    python benchmarks/sweep.py recipes/dvd_ppo.py --grid gae_lambda=0.9,0.95,1.0 --seeds 100 101 --env maze
    python benchmarks/sweep.py recipes/qd_ppo.py --grid gae_lambda=0.95,1.0 --grid lr=3e-4,1e-3 --ray HEAD:6379
    python benchmarks/sweep.py recipes/htse_point.py --grid gae_lambda=0.95,1.0 --seeds 100 -- --iterations 200
    python benchmarks/sweep.py recipes/dvd_ppo.py --grid gae_lambda=0.95,1.0 --table-only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.study import (
    RunSpec,
    add_study_arguments,
    check_grid_fields,
    parse_grid,
    sweep_commits,
    sweep_rows,
    sweep_specs,
    sweep_table,
)

ROOT = Path(__file__).resolve().parents[1]


def aggregate(out_dir: Path, rank_by: str) -> list[dict[str, Any]]:
    """Write ``sweep.md`` and ``sweep.json`` from every finished run under ``out_dir``.

    Raises:
        RuntimeError: if no run has finished.
    """
    rows = sweep_rows(out_dir, rank_by)
    if not rows:
        raise RuntimeError(f"no finished run under {out_dir / 'runs'}")
    (out_dir / "sweep.md").write_text(sweep_table(rows, rank_by))
    print(f"wrote {out_dir / 'sweep.md'}")
    write_results(
        out_dir / "sweep.json",
        "sweep",
        rows,
        commit=", ".join(sorted(sweep_commits(out_dir, rows))) or None,
        rank_by=rank_by,
    )
    return rows


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The sweep's own flags, and the recipe flags after ``--``."""
    cut = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description="Run one recipe over a grid of config fields and seeds.")
    parser.add_argument("recipe", type=Path, help="the recipe script, e.g. recipes/dvd_ppo.py")
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2",
        help="a config field and its values (repeat)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of every cell (default: 0)")
    parser.add_argument("--env", default="point", help="the task of every run (default: point)")
    parser.add_argument(
        "--out-dir", type=Path, default=None, help="default: benchmarks/results/sweep_<recipe>_<env>"
    )
    parser.add_argument("--rank-by", default="median_return", help="final metric that orders the table")
    parser.add_argument("--table-only", action="store_true", help="only aggregate the finished runs")
    add_study_arguments(parser)
    return parser.parse_args(argv[:cut]), argv[cut + 1 :]


def main(argv: list[str] | None = None) -> None:
    args, extra = parse_args(list(sys.argv[1:] if argv is None else argv))
    script = args.recipe.resolve()
    out_dir = (args.out_dir or ROOT / "benchmarks" / "results" / f"sweep_{script.stem}_{args.env}").absolute()
    if not args.table_only:

        def runs() -> list[RunSpec]:
            if not script.is_file():
                raise ValueError(f"recipe {args.recipe} is not a file")
            grid = parse_grid(args.grid)
            if not grid:
                raise ValueError("--grid: give at least one FIELD=V1,V2,...")
            check_grid_fields(script, grid, cwd=ROOT)
            return sweep_specs(script, grid, args.seeds, args.env, out_dir, extra)

        report = run_or_exit(runs, args, ROOT)
        exit_on_failed_runs(report, lambda: aggregate(out_dir, args.rank_by))
    aggregate(out_dir, args.rank_by)


if __name__ == "__main__":
    main()
