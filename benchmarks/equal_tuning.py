"""Equal tuning: one sweep for every method at the comparison's budget, and the value each method gets.

Each method (HTSE, DvD-PPO, QD-PPO) runs the same grid (by default GAE lambda 0.95 / 1.0) on tuning seeds
that the comparison does not use (100 and 101), with the population budget ``benchmarks/compare.py`` gives
it; per method the cell with the highest mean success rate is picked, ties broken by the higher mean
QD-score, then (a task without an archive, such as the intersection, has no QD-score) the higher mean
median return. All runs form one study, so ``--jobs 2`` keeps two runs going across the methods; finished runs
are skipped and interrupted ones resumed, as in ``compare.py``.

    python benchmarks/equal_tuning.py --env maze --jobs 2
    python benchmarks/equal_tuning.py --env intersection --table-only

Writes ``benchmarks/results/tuning_<env>/``: ``<method>_<env>/`` per method (``runs/``, ``sweep.md``,
``sweep.json``, as ``benchmarks/sweep.py`` writes them) and ``choice.md`` / ``choice.json``: every cell of
every method with its mean success rate and QD-score over the seeds, and the pick.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shlex
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit
from compare import METHODS, SHARED, flags, htse_defaults, recipe_script

from torchrl_htse.study import add_study_arguments

ROOT = Path(__file__).resolve().parents[1]
#: each method's folder name under ``tuning_<env>/``: ``<prefix>_<env>``
PREFIX: dict[str, str] = {"HTSE": "htse", "DvD-PPO": "dvd", "QD-PPO": "qd"}
#: the tuning seeds: none of them is a seed of the comparison (0 .. seeds - 1)
TUNING_SEEDS = (100, 101)
#: what a pick compares, in order (mean over the tuning seeds, higher is better)
PICK_ORDER = ("success_rate", "qd_score", "median_return")


def method_dir(out_dir: Path, method: str, env: str) -> Path:
    """The folder of one method's sweep, e.g. ``tuning_maze/dvd_maze``."""
    return out_dir / f"{PREFIX[method]}_{env}"


def _mean(row: dict[str, Any], metric: str) -> float:
    """The mean, rounded to 6 digits so that equal rates are equal (0.6 + 0.6 against 0.7 + 0.5 in floats)."""
    cell = row["metrics"].get(metric)
    return -math.inf if cell is None or math.isnan(cell["mean"]) else round(cell["mean"], 6)


def pick(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The cell with the highest mean success rate, then QD-score, then median return; the first of equals.

    A task without an archive (``Task.archive_metrics=False``) has no QD-score: its ties go to the median
    return.

    Examples:
        >>> rows = [
        ...     {"cell": "gae_lambda=0.95", "metrics": {"success_rate": {"mean": 0.2}, "qd_score": {"mean": 9.0}}},
        ...     {"cell": "gae_lambda=1.0", "metrics": {"success_rate": {"mean": 0.2}, "qd_score": {"mean": 12.0}}},
        ... ]
        >>> pick(rows)["cell"]
        'gae_lambda=1.0'
        >>> no_archive = [
        ...     {"cell": "gae_lambda=0.95", "metrics": {"success_rate": {"mean": 0.6}, "median_return": {"mean": -88.0}}},
        ...     {"cell": "gae_lambda=1.0", "metrics": {"success_rate": {"mean": 0.6}, "median_return": {"mean": -76.0}}},
        ... ]
        >>> pick(no_archive)["cell"]
        'gae_lambda=1.0'
    """
    if not rows:
        raise ValueError("rows: no cell has a finished run")
    return max(rows, key=lambda r: tuple(_mean(r, metric) for metric in PICK_ORDER))


def _mean_std(cell: dict[str, float] | None, digits: int) -> str:
    if cell is None or math.isnan(cell["mean"]):
        return "n/a"
    return f"{cell['mean']:.{digits}f} ± {cell['std']:.{digits}f}"


def choice_table(choices: dict[str, dict[str, Any]], env: str) -> str:
    """Markdown: every method's cells with mean success and QD-score, and which one each method gets."""
    lines = [
        "| method | cell | seeds | success rate | QD-score | median return | picked |",
        "|---|---|---|---|---|---|---|",
    ]
    for method, choice in choices.items():
        for row in choice["rows"]:
            seeds = ", ".join(map(str, row["seeds"]))
            picked = "yes" if row["cell"] == choice["picked"] else ""
            success = _mean_std(row["metrics"].get("success_rate"), 2)
            qd = _mean_std(row["metrics"].get("qd_score"), 0)
            median = _mean_std(row["metrics"].get("median_return"), 1)
            lines.append(f"| {method} | {row['cell']} | {seeds} | {success} | {qd} | {median} | {picked} |")
    return (
        "\n".join(lines)
        + f"\n\n{env.upper()}, final evaluation of each run, mean ± std over the tuning seeds; per method the cell "
        "with the highest mean success rate is picked, then the highest mean QD-score, then the highest mean "
        "median return.\n"
    )


def budget_for(env: str, extra: list[str]) -> dict[str, int]:
    """The comparison's population budget on ``env`` (``compare.SHARED``), with any of it that ``extra`` sets.

    Examples:
        >>> budget_for("point", ["--iterations", "2", "--lr", "1e-3"])["iterations"]
        2
        >>> budget_for("maze", [])["iterations"]
        1200
    """
    budget = {k: v for k, v in htse_defaults(env).items() if k in SHARED}
    parser = argparse.ArgumentParser(add_help=False)
    for name in SHARED:
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=int)
    given, _ = parser.parse_known_args(extra)
    return {**budget, **{k: v for k, v in vars(given).items() if v is not None}}


def specs(
    env: str,
    grid: dict[str, list[str]],
    seeds: list[int],
    out_dir: Path,
    extra: list[str],
    htse_extra: list[str] = (),
) -> list:
    """Every (method, cell, seed) run, each method at the comparison's budget for ``env``; ``extra`` goes to
    every run, ``htse_extra`` to HTSE's only."""
    budget = budget_for(env, extra)
    out = []
    for method in METHODS:
        script = recipe_script(method)
        sweep.check_fields(script, grid)
        own = [*flags(budget), *extra, *(htse_extra if method == "HTSE" else ())]
        runs = sweep.run_specs(script, grid, seeds, env, method_dir(out_dir, method, env), own)
        # one study over every method: its runs need names of their own and the budget checked on resume
        out += [
            dataclasses.replace(spec, name=f"{method} {spec.name}", expect={**spec.expect, **budget})
            for spec in runs
        ]
    return out


def aggregate(out_dir: Path, env: str) -> dict[str, dict[str, Any]]:
    """Each method's ``sweep.md`` / ``sweep.json``, then ``choice.md`` / ``choice.json``; returns the choices.

    Raises:
        RuntimeError: if no method has a finished run.
    """
    choices, commits = {}, set()
    for method in METHODS:
        folder = method_dir(out_dir, method, env)
        if not (folder / "runs").is_dir() or not sweep.cell_rows(folder):
            continue
        rows = sweep.aggregate(folder, "success_rate")
        choices[method] = {"picked": pick(rows)["cell"], "rows": rows}
        commits |= sweep.run_commits(folder, rows)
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

        def runs() -> list:
            grid = sweep.parse_grid(args.grid or ["gae_lambda=0.95,1.0"])
            return specs(args.env, grid, args.seeds, out_dir, extra, shlex.split(args.htse_flags))

        report = run_or_exit(runs, args, ROOT)
        exit_on_failed_runs(report, lambda: aggregate(out_dir, args.env))
    aggregate(out_dir, args.env)


if __name__ == "__main__":
    main()
