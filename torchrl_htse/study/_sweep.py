"""A sweep: one recipe over a grid of config fields and seeds, and the table of its cells.

Every (cell, seed) is one run of the recipe with the cell's fields as flags, in its own folder:

    <out_dir>/runs/<field>=<value>[+<field>=<value>...]/seed<s>/<recipe>-<time>/
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ._spec import RunSpec

#: flags a sweep sets itself, so no grid may hold them
RESERVED_FIELDS = ("seed", "env", "runs", "resume")


def parse_grid_value(text: str) -> Any:
    """A grid value as the run's config.json holds it: a JSON number, boolean or null, else the text.

    Examples:
        >>> parse_grid_value("0.95"), parse_grid_value("true"), parse_grid_value("maze")
        (0.95, True, 'maze')
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def grid_flag(field: str, value: str) -> tuple[str, ...]:
    """The command-line flags of one grid value: ``--field value``, or for a boolean ``--field`` /
    ``--no-field`` (the recipes' boolean flags take no value).

    Examples:
        >>> grid_flag("gae_lambda", "0.95"), grid_flag("keep_successful", "true"), grid_flag("hold_kept", "false")
        (('--gae-lambda', '0.95'), ('--keep-successful',), ('--no-hold-kept',))
    """
    flag = field.replace("_", "-")
    parsed = parse_grid_value(value)
    if isinstance(parsed, bool):
        return (f"--{flag}",) if parsed else (f"--no-{flag}",)
    return (f"--{flag}", value)


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``["gae_lambda=0.95,1.0", "lr=1e-3"]`` -> ``{"gae_lambda": ["0.95", "1.0"], "lr": ["1e-3"]}``.

    Raises:
        ValueError: naming ``--grid``, for an item without ``FIELD=V1,...``, a field given twice or one the
            sweep sets itself (:data:`RESERVED_FIELDS`).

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
        if field in grid or field in RESERVED_FIELDS:
            raise ValueError(f"--grid field {field!r} is given twice or is set by the sweep itself")
        grid[field] = choices
    return grid


def grid_cells(grid: Mapping[str, Sequence[str]]) -> list[dict[str, str]]:
    """Every combination of the grid's values, in the order given.

    Examples:
        >>> [cell_name(c) for c in grid_cells({"gae_lambda": ["0.95", "1.0"], "lr": ["1e-3"]})]
        ['gae_lambda=0.95+lr=1e-3', 'gae_lambda=1.0+lr=1e-3']
    """
    return [dict(zip(grid, values)) for values in itertools.product(*grid.values())]


def cell_name(cell: Mapping[str, str]) -> str:
    """The cell's folder name.

    Examples:
        >>> cell_name({"gae_lambda": "1.0"})
        'gae_lambda=1.0'
    """
    return "+".join(f"{field}={value}" for field, value in cell.items())


def check_grid_fields(script: Path, grid: Mapping[str, Sequence[str]], *, cwd: Path | None = None) -> None:
    """Refuse grid fields that are not flags of the recipe (read from its ``--help``) before any run starts.

    Args:
        script: the recipe.
        grid: the sweep's grid (:func:`parse_grid`).

    Keyword Args:
        cwd: where ``script --help`` runs (default: the current folder).

    Raises:
        ValueError: naming the fields that are not flags, or with the recipe's error if ``--help`` fails.
    """
    result = subprocess.run(
        [sys.executable, str(script), "--help"], capture_output=True, text=True, cwd=cwd, check=False
    )
    if result.returncode != 0:
        raise ValueError(f"{script} --help failed:\n{result.stderr[-2000:]}")
    # a boolean field is listed as "--field, --no-field"
    flags = {token.strip(",") for token in result.stdout.split()}
    unknown = [f for f in grid if f"--{f.replace('_', '-')}" not in flags]
    if unknown:
        raise ValueError(f"--grid fields {unknown} are not flags of {script} (see {script.name} --help)")


def sweep_specs(
    script: Path,
    grid: Mapping[str, Sequence[str]],
    seeds: Sequence[int],
    env: str,
    out_dir: Path,
    extra: Sequence[str] = (),
) -> list[RunSpec]:
    """Every (cell, seed) run of the sweep, cell by cell; ``extra`` flags go to every run.

    Each run expects its config to hold its env, seed and cell (:meth:`Study.check` refuses one that does not).

    Examples:
        >>> specs = sweep_specs(Path("recipes/dvd_ppo.py"), {"gae_lambda": ["0.95", "1.0"]}, [100], "maze",
        ...                     Path("out"), ["--iterations", "2"])
        >>> [spec.name for spec in specs]
        ['gae_lambda=0.95 seed 100', 'gae_lambda=1.0 seed 100']
        >>> specs[1].args
        ('--env', 'maze', '--seed', '100', '--gae-lambda', '1.0', '--iterations', '2')
        >>> specs[1].folder.parts[-3:], specs[1].expect
        (('runs', 'gae_lambda=1.0', 'seed100'), {'env': 'maze', 'seed': 100, 'gae_lambda': 1.0})
    """
    specs = []
    for cell in grid_cells(grid):
        for seed in seeds:
            flags = [x for field, value in cell.items() for x in grid_flag(field, value)]
            specs.append(
                RunSpec(
                    f"{cell_name(cell)} seed {seed}",
                    script,
                    out_dir / "runs" / cell_name(cell) / f"seed{seed}",
                    args=("--env", env, "--seed", str(seed), *flags, *extra),
                    expect={"env": env, "seed": seed, **{f: parse_grid_value(v) for f, v in cell.items()}},
                )
            )
    return specs


def sweep_rows(out_dir: Path, rank_by: str | None = None) -> list[dict[str, Any]]:
    """Per cell folder under ``out_dir/runs``: its fields, finished seeds, and mean / std of each final metric.

    Args:
        out_dir: the sweep's folder; a cell without a finished run (a ``summary.json``) is left out, and a
            sweep without ``runs/`` has no rows.
        rank_by: a final metric: the rows come best (highest mean) first, cells without it last. Default: in
            the order of the cells' folder names.

    Returns:
        One row per cell: ``{"cell", "fields", "seeds", "metrics": {name: {"mean", "std"}}, "runs"}``, each
        run relative to ``out_dir``.

    Examples:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> for lam, seed, rate in [("0.95", 100, 0.2), ("0.95", 101, 0.4), ("1.0", 100, 0.5)]:
        ...     run = out / "runs" / f"gae_lambda={lam}" / f"seed{seed}" / "dvd_ppo_maze-1"
        ...     run.mkdir(parents=True)
        ...     _ = (run / "summary.json").write_text(json.dumps({"final": {"success_rate": rate}}))
        >>> rows = sweep_rows(out, rank_by="success_rate")
        >>> [(row["cell"], row["seeds"], round(row["metrics"]["success_rate"]["mean"], 2)) for row in rows]
        [('gae_lambda=1.0', [100], 0.5), ('gae_lambda=0.95', [100, 101], 0.3)]
    """
    rows = []
    runs_dir = Path(out_dir) / "runs"
    if not runs_dir.is_dir():
        return rows
    for folder in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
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
    if rank_by is not None:
        rows.sort(key=lambda r: -r["metrics"].get(rank_by, {"mean": -math.inf})["mean"])
    return rows


def sweep_table(rows: Sequence[Mapping[str, Any]], rank_by: str) -> str:
    """The cells (:func:`sweep_rows`) as a markdown table, the ``rank_by`` column first; mean ± std over seeds.

    Examples:
        >>> rows = [{"fields": {"gae_lambda": "1.0"}, "seeds": [100, 101],
        ...          "metrics": {"qd_score": {"mean": 2790.0, "std": 1.1}, "success_rate": {"mean": 0.5, "std": 0.14}}}]
        >>> print(sweep_table(rows, "success_rate"))
        | gae_lambda | seeds | success_rate | qd_score |
        |---|---|---|---|
        | 1.0 | 2 | 0.5 ± 0.14 | 2.79e+03 ± 1.1 |
        <BLANKLINE>
        Final evaluation of each run, mean ± std over seeds; best success_rate first.
        <BLANKLINE>
    """
    fields = list(rows[0]["fields"]) if rows else []
    metrics = sorted({m for r in rows for m in r["metrics"]}, key=lambda m: (m != rank_by, m))
    lines = [
        "| " + " | ".join([*fields, "seeds", *metrics]) + " |",
        "|" + "---|" * (len(fields) + 1 + len(metrics)),
    ]
    for row in rows:
        cells = [row["fields"].get(f, "") for f in fields] + [str(len(row["seeds"]))]
        for m in metrics:
            cell = row["metrics"].get(m)
            cells.append(
                "n/a"
                if cell is None or math.isnan(cell["mean"])
                else f"{cell['mean']:.3g} ± {cell['std']:.2g}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return (
        "\n".join(lines) + f"\n\nFinal evaluation of each run, mean ± std over seeds; best {rank_by} first.\n"
    )


def sweep_commits(out_dir: Path, rows: Sequence[Mapping[str, Any]]) -> set[str]:
    """The commits of the code that made the rows' runs, as their ``summary.json`` say (runs from before
    summaries recorded it are left out).

    Examples:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> (out / "run-1").mkdir()
        >>> _ = (out / "run-1" / "summary.json").write_text('{"final": {}, "commit": "abc1234"}')
        >>> sweep_commits(out, [{"runs": ["run-1"]}])
        {'abc1234'}
    """
    return {
        str(commit)
        for row in rows
        for run in row["runs"]
        if (commit := json.loads((Path(out_dir) / run / "summary.json").read_text()).get("commit"))
        is not None
    }
