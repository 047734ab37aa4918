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
import itertools
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.study import RunSpec, add_study_arguments

ROOT = Path(__file__).resolve().parents[1]


def parse_value(text: str) -> Any:
    """A grid value as the run's config.json holds it: a JSON number, boolean or null, else the text.

    Examples:
        >>> parse_value("0.95"), parse_value("true"), parse_value("maze")
        (0.95, True, 'maze')
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_grid(items: list[str]) -> dict[str, list[str]]:
    """``["gae_lambda=0.95,1.0", "lr=1e-3"]`` -> ``{"gae_lambda": ["0.95", "1.0"], "lr": ["1e-3"]}``.

    Examples:
        >>> parse_grid(["gae_lambda=0.95,1.0", "num-agents=4"])
        {'gae_lambda': ['0.95', '1.0'], 'num_agents': ['4']}
        >>> parse_grid(["gae_lambda"])
        Traceback (most recent call last):
        ...
        ValueError: --grid takes FIELD=V1,V2,...; got 'gae_lambda'
    """
    grid: dict[str, list[str]] = {}
    for item in items:
        field, _, values = item.partition("=")
        field = field.strip().replace("-", "_")
        choices = [v.strip() for v in values.split(",") if v.strip()]
        if not field or not choices:
            raise ValueError(f"--grid takes FIELD=V1,V2,...; got {item!r}")
        if field in grid or field in ("seed", "env", "runs", "resume"):
            raise ValueError(f"--grid field {field!r} is given twice or is set by the sweep itself")
        grid[field] = choices
    return grid


def cells(grid: dict[str, list[str]]) -> list[dict[str, str]]:
    """Every combination of the grid's values, in the order given.

    Examples:
        >>> [cell_name(c) for c in cells({"gae_lambda": ["0.95", "1.0"], "lr": ["1e-3"]})]
        ['gae_lambda=0.95+lr=1e-3', 'gae_lambda=1.0+lr=1e-3']
    """
    return [dict(zip(grid, values)) for values in itertools.product(*grid.values())]


def cell_name(cell: dict[str, str]) -> str:
    """The cell's folder name."""
    return "+".join(f"{field}={value}" for field, value in cell.items())


def check_fields(script: Path, grid: dict[str, list[str]]) -> None:
    """Refuse grid fields that are not flags of the recipe (read from its ``--help``) before any run starts.

    Raises:
        ValueError: naming the fields that are not flags.
    """
    result = subprocess.run(
        [sys.executable, str(script), "--help"], capture_output=True, text=True, cwd=ROOT, check=False
    )
    if result.returncode != 0:
        raise ValueError(f"{script} --help failed:\n{result.stderr[-2000:]}")
    unknown = [f for f in grid if f"--{f.replace('_', '-')}" not in result.stdout.split()]
    if unknown:
        raise ValueError(f"--grid fields {unknown} are not flags of {script} (see {script.name} --help)")


def run_specs(
    script: Path, grid: dict[str, list[str]], seeds: list[int], env: str, out_dir: Path, extra: list[str]
) -> list[RunSpec]:
    """Every (cell, seed) run of the sweep, cell by cell."""
    specs = []
    for cell in cells(grid):
        for seed in seeds:
            flags = [x for field, value in cell.items() for x in (f"--{field.replace('_', '-')}", value)]
            specs.append(
                RunSpec(
                    f"{cell_name(cell)} seed {seed}",
                    script,
                    out_dir / "runs" / cell_name(cell) / f"seed{seed}",
                    args=("--env", env, "--seed", str(seed), *flags, *extra),
                    expect={"env": env, "seed": seed, **{f: parse_value(v) for f, v in cell.items()}},
                )
            )
    return specs


def cell_rows(out_dir: Path) -> list[dict[str, Any]]:
    """Per cell folder under ``out_dir/runs``: its fields, finished seeds, and mean / std of each final metric."""
    rows = []
    for folder in sorted(p for p in (out_dir / "runs").iterdir() if p.is_dir()):
        finals, runs = {}, []
        for seed_folder in sorted(folder.glob("seed*")):
            summaries = sorted(seed_folder.glob("*/summary.json"))
            if summaries:
                finals[int(seed_folder.name.removeprefix("seed"))] = json.loads(summaries[-1].read_text())[
                    "final"
                ]
                runs.append(str(summaries[-1].parent.relative_to(out_dir)))
        if not finals:
            continue
        names = sorted({k for f in finals.values() for k, v in f.items() if isinstance(v, int | float)})
        metrics = {}
        for name in names:
            values = [float(f[name]) for f in finals.values() if name in f]
            std = statistics.stdev(values) if len(values) > 1 else 0.0
            metrics[name] = {"mean": statistics.fmean(values), "std": std}
        fields = dict(part.split("=", 1) for part in folder.name.split("+"))
        rows.append(
            {"cell": folder.name, "fields": fields, "seeds": sorted(finals), "metrics": metrics, "runs": runs}
        )
    return rows


def markdown_table(rows: list[dict[str, Any]], rank_by: str) -> str:
    """The cells as a markdown table, best ``rank_by`` first; every metric as mean ± std over seeds."""
    fields = list(rows[0]["fields"]) if rows else []
    metrics = sorted({m for r in rows for m in r["metrics"]}, key=lambda m: (m != rank_by, m))
    lines = [
        "| " + " | ".join([*fields, "seeds", *metrics]) + " |",
        "|" + "---|" * (len(fields) + 1 + len(metrics)),
    ]
    for row in rows:
        cells_ = [row["fields"].get(f, "") for f in fields] + [str(len(row["seeds"]))]
        for m in metrics:
            cell = row["metrics"].get(m)
            cells_.append(
                "n/a"
                if cell is None or math.isnan(cell["mean"])
                else f"{cell['mean']:.3g} ± {cell['std']:.2g}"
            )
        lines.append("| " + " | ".join(cells_) + " |")
    return (
        "\n".join(lines) + f"\n\nFinal evaluation of each run, mean ± std over seeds; best {rank_by} first.\n"
    )


def aggregate(out_dir: Path, rank_by: str) -> list[dict[str, Any]]:
    """Write ``sweep.md`` and ``sweep.json`` from every finished run under ``out_dir``.

    Raises:
        RuntimeError: if no run has finished.
    """
    rows = cell_rows(out_dir) if (out_dir / "runs").is_dir() else []
    if not rows:
        raise RuntimeError(f"no finished run under {out_dir / 'runs'}")
    rows.sort(key=lambda r: -r["metrics"].get(rank_by, {"mean": -math.inf})["mean"])
    (out_dir / "sweep.md").write_text(markdown_table(rows, rank_by))
    print(f"wrote {out_dir / 'sweep.md'}")
    write_results(
        out_dir / "sweep.json",
        "sweep",
        rows,
        commit=", ".join(sorted(run_commits(out_dir, rows))) or None,
        rank_by=rank_by,
    )
    return rows


def run_commits(out_dir: Path, rows: list[dict[str, Any]]) -> set[str]:
    """The commits of the code that made the rows' runs, as their ``summary.json`` say (runs from before
    summaries recorded it are left out)."""
    return {
        str(commit)
        for row in rows
        for run in row["runs"]
        if (commit := json.loads((out_dir / run / "summary.json").read_text()).get("commit")) is not None
    }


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

        def runs() -> list:
            if not script.is_file():
                raise ValueError(f"recipe {args.recipe} is not a file")
            grid = parse_grid(args.grid)
            if not grid:
                raise ValueError("--grid: give at least one FIELD=V1,V2,...")
            check_fields(script, grid)
            return run_specs(script, grid, args.seeds, args.env, out_dir, extra)

        report = run_or_exit(runs, args, ROOT)
        exit_on_failed_runs(report, lambda: aggregate(out_dir, args.rank_by))
    aggregate(out_dir, args.rank_by)


if __name__ == "__main__":
    main()
