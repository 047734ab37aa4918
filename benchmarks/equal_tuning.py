"""Equal tuning: one sweep for every method at the comparison's budget, and the value each method gets.

Each method (HTSE, DvD-PPO, QD-PPO) runs the same grid (by default GAE lambda 0.95 / 1.0) on tuning seeds
that the comparison does not use (100 and 101), with the population budget ``benchmarks/compare.py`` gives
it; MAP-Elites, which has no GAE, sweeps two values of its own knob instead (``OWN_GRIDS``: its emitter's
noise scale) where the task has a descriptor box (``--methods`` picks fewer). Per method the cell with the
highest mean success rate is picked, ties broken by the higher mean QD-score, then (a task without an
archive, such as the intersection, has no QD-score) the higher mean median return. All runs form one study,
so ``--jobs 2`` keeps two runs going across the methods; finished runs are skipped and interrupted ones
resumed, as in ``compare.py``.

    python benchmarks/equal_tuning.py --env maze --jobs 2
    python benchmarks/equal_tuning.py --env ant_omni --methods HTSE MAP-Elites --jobs 2
    python benchmarks/equal_tuning.py --env intersection --table-only

Writes ``benchmarks/results/tuning_<env>/``: ``<method>_<env>/`` per method (``runs/``, ``sweep.md``,
``sweep.json``, as ``benchmarks/sweep.py`` writes them) and ``choice.md`` / ``choice.json``: every cell of
every method with its mean success rate and QD-score over the seeds, and the pick.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.comparison import (
    PICK_ORDER,
    TUNING_PREFIX,
    TUNING_SEEDS,
    choice_table,
    pick_cell,
    tuning_dir,
    tuning_specs,
)
from torchrl_htse.study import RunSpec, add_study_arguments, parse_grid, sweep_commits, sweep_rows

ROOT = Path(__file__).resolve().parents[1]


def aggregate(out_dir: Path, env: str) -> dict[str, dict[str, Any]]:
    """Each method's ``sweep.md`` / ``sweep.json``, then ``choice.md`` / ``choice.json``; returns the choices.

    Raises:
        RuntimeError: if no method has a finished run.
    """
    choices, commits = {}, set()
    for method in TUNING_PREFIX:
        folder = tuning_dir(out_dir, method, env)
        if not sweep_rows(folder):
            continue
        rows = sweep.aggregate(folder, "success_rate")
        choices[method] = {"picked": pick_cell(rows)["cell"], "rows": rows}
        commits |= sweep_commits(folder, rows)
    if not choices:
        raise RuntimeError(f"no finished run under {out_dir}")
    (out_dir / "choice.md").write_text(choice_table(choices, env))
    print(f"wrote {out_dir / 'choice.md'}")
    write_results(
        out_dir / "choice.json",
        "equal_tuning",
        choices,
        commit=", ".join(sorted(commits)) or None,
        env=env,
        rule=", then ".join(PICK_ORDER),
    )
    return choices


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The tool's own flags, and the recipe flags after ``--`` (given to every run)."""
    cut = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description="One sweep for every method at the comparison's budget.")
    parser.add_argument("--env", default="point", help="the task (default: point)")
    parser.add_argument(
        "--grid",
        action="append",
        default=None,
        metavar="FIELD=V1,V2",
        help="a config field and its values (repeat; default: gae_lambda=0.95,1.0)",
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=list(TUNING_SEEDS), help="tuning seeds (default: 100 101)"
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        choices=list(TUNING_PREFIX),
        help="methods to tune (default: all, MAP-Elites only on a task with a descriptor box)",
    )
    parser.add_argument("--out-dir", type=Path, default=None, help="default: benchmarks/results/tuning_<env>")
    parser.add_argument("--table-only", action="store_true", help="only aggregate the finished runs")
    parser.add_argument(
        "--htse-flags",
        default="",
        help="flags for HTSE's runs only, as one string (its data policy and embedding model, e.g. "
        "'--data-frames 6400'); flags after -- go to every run",
    )
    add_study_arguments(parser)
    return parser.parse_args(argv[:cut]), argv[cut + 1 :]


def main(argv: list[str] | None = None) -> None:
    args, extra = parse_args(list(sys.argv[1:] if argv is None else argv))
    out_dir = (args.out_dir or ROOT / "benchmarks" / "results" / f"tuning_{args.env}").absolute()
    if not args.table_only:

        def runs() -> list[RunSpec]:
            grid = parse_grid(args.grid or ["gae_lambda=0.95,1.0"])
            return tuning_specs(
                args.env,
                grid,
                args.seeds,
                out_dir,
                recipes=ROOT / "recipes",
                extra=extra,
                htse_extra=shlex.split(args.htse_flags),
                methods=args.methods,
            )

        report = run_or_exit(runs, args, ROOT)
        exit_on_failed_runs(report, lambda: aggregate(out_dir, args.env))
    aggregate(out_dir, args.env)


if __name__ == "__main__":
    main()
