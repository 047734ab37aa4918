"""Equal tuning: every method sweeps the same grid on seeds the comparison does not use, and gets its best cell.

Every method runs the grid at the comparison's budget (:func:`tuning_specs`, one study over all of them),
each in its own sweep folder (:func:`tuning_dir`). Each method's cells are the rows of
:func:`torchrl_htse.study.sweep_rows`; :func:`pick_cell` chooses one by :data:`PICK_ORDER` and
:func:`choice_table` shows every method's cells and picks.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_htse.study import RunSpec, check_grid_fields, sweep_specs

from ._runs import RECIPES, SHARED_FIELDS, budget_flags, default_methods, htse_budget

#: the tuning seeds: none of them is a seed of the comparison (0 .. seeds - 1)
TUNING_SEEDS: tuple[int, ...] = (100, 101)
#: what a pick compares, in order (mean over the tuning seeds, higher is better)
PICK_ORDER: tuple[str, ...] = ("success_rate", "qd_score", "median_return")
#: each method's folder name under the tuning folder: ``<prefix>_<env>``
TUNING_PREFIX: dict[str, str] = {"HTSE": "htse", "DvD-PPO": "dvd", "QD-PPO": "qd", "MAP-Elites": "me"}
#: the methods without the PPO methods' fields: each sweeps a knob of its own instead of the shared grid, two
#: values as well (MAP-Elites: the scale of its iso+line emitter's Gaussian noise, QDax's default and 4x)
OWN_GRIDS: dict[str, dict[str, list[str]]] = {"MAP-Elites": {"iso_sigma": ["0.005", "0.02"]}}


def tuning_dir(out_dir: Path, method: str, env: str) -> Path:
    """The folder of one method's sweep.

    Raises:
        ValueError: if ``method`` is not one tuned (:data:`TUNING_PREFIX`: HTSE-paper runs HTSE's settings).

    Examples:
        >>> tuning_dir(Path("tuning_maze"), "DvD-PPO", "maze").as_posix()
        'tuning_maze/dvd_maze'
    """
    if method not in TUNING_PREFIX:
        raise ValueError(f"method must be one of {list(TUNING_PREFIX)}, got {method!r}")
    return Path(out_dir) / f"{TUNING_PREFIX[method]}_{env}"


def tuned_methods(env: str) -> list[str]:
    """The methods tuned on ``env``: those of :data:`TUNING_PREFIX` a comparison runs there by default
    (:func:`~torchrl_htse.comparison.default_methods`: MAP-Elites where the task has a descriptor box).

    Examples:
        >>> tuned_methods("ant_omni"), tuned_methods("intersection")
        (['HTSE', 'DvD-PPO', 'QD-PPO', 'MAP-Elites'], ['HTSE', 'DvD-PPO', 'QD-PPO'])
    """
    from torchrl_htse.tasks import resolve_task

    return [m for m in default_methods(resolve_task(env)) if m in TUNING_PREFIX]


def tuning_budget(env: str, flags: Sequence[str] = ()) -> dict[str, int]:
    """The comparison's population budget on ``env`` (:data:`~torchrl_htse.comparison.SHARED_FIELDS` of
    :func:`~torchrl_htse.comparison.htse_budget`), with any of it that the recipe ``flags`` set.

    Examples:
        >>> tuning_budget("point", ["--iterations", "2", "--lr", "1e-3"])["iterations"]
        2
        >>> tuning_budget("maze")["iterations"]
        1200
    """
    budget = {k: v for k, v in htse_budget(env).items() if k in SHARED_FIELDS}
    parser = argparse.ArgumentParser(add_help=False)
    for name in SHARED_FIELDS:
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=int)
    given, _ = parser.parse_known_args(list(flags))
    return {**budget, **{k: v for k, v in vars(given).items() if v is not None}}


def tuning_specs(
    env: str,
    grid: Mapping[str, Sequence[str]],
    seeds: Sequence[int],
    out_dir: Path,
    *,
    recipes: Path,
    extra: Sequence[str] = (),
    htse_extra: Sequence[str] = (),
    methods: Sequence[str] | None = None,
) -> list[RunSpec]:
    """Every (method, cell, seed) run, each method at the comparison's budget for ``env`` (:func:`tuning_budget`).

    The methods of :data:`OWN_GRIDS` sweep their own grid instead of ``grid``.

    Args:
        env: the task of every run.
        grid: the grid every method sweeps (:func:`torchrl_htse.study.parse_grid`).
        seeds: the tuning seeds (:data:`TUNING_SEEDS`: none of the comparison's).
        out_dir: the tuning folder; each method's sweep goes in its :func:`tuning_dir`.

    Keyword Args:
        recipes: the folder of the recipes (:data:`~torchrl_htse.comparison.RECIPES`).
        extra: recipe flags for every run.
        htse_extra: recipe flags for HTSE's runs only (its data policy and embedding model).
        methods: the methods tuned, of :data:`TUNING_PREFIX` (default: :func:`tuned_methods` of ``env``).

    Raises:
        ValueError: naming ``methods`` if one is not tuned, or if a grid field is not a flag of some method's
            recipe (:func:`torchrl_htse.study.check_grid_fields`).
    """
    methods = tuned_methods(env) if methods is None else list(methods)
    unknown = [m for m in methods if m not in TUNING_PREFIX]
    if unknown:
        raise ValueError(
            f"methods: {unknown} are not tuned (of {list(TUNING_PREFIX)}; HTSE-paper runs HTSE's)"
        )
    budget = tuning_budget(env, extra)
    out = []
    for method in [m for m in TUNING_PREFIX if m in methods]:
        script = Path(recipes) / RECIPES[method]
        own_grid = OWN_GRIDS.get(method, grid)
        check_grid_fields(script, own_grid)
        own = [*budget_flags(budget), *extra, *(htse_extra if method == "HTSE" else ())]
        runs = sweep_specs(script, own_grid, seeds, env, tuning_dir(out_dir, method, env), own)
        # one study over every method: its runs need names of their own and the budget checked on resume
        out += [
            dataclasses.replace(spec, name=f"{method} {spec.name}", expect={**spec.expect, **budget})
            for spec in runs
        ]
    return out


def _mean(row: Mapping[str, Any], metric: str) -> float:
    """The mean, rounded to 6 digits so that equal rates are equal (0.6 + 0.6 against 0.7 + 0.5 in floats)."""
    cell = row["metrics"].get(metric)
    return -math.inf if cell is None or math.isnan(cell["mean"]) else round(cell["mean"], 6)


def pick_cell(rows: Sequence[Mapping[str, Any]]) -> Mapping[str, Any]:
    """The cell with the highest mean success rate, then QD-score, then median return; the first of equals.

    A task without an archive (``Task.archive_metrics=False``) has no QD-score: its ties go to the median
    return. Means equal to 6 digits are equal (float32 rates average to different last digits).

    Args:
        rows: one method's cells (:func:`torchrl_htse.study.sweep_rows`).

    Raises:
        ValueError: if ``rows`` is empty.

    Examples:
        >>> rows = [
        ...     {"cell": "gae_lambda=0.95", "metrics": {"success_rate": {"mean": 0.2}, "qd_score": {"mean": 9.0}}},
        ...     {"cell": "gae_lambda=1.0", "metrics": {"success_rate": {"mean": 0.2}, "qd_score": {"mean": 12.0}}},
        ... ]
        >>> pick_cell(rows)["cell"]
        'gae_lambda=1.0'
        >>> no_archive = [
        ...     {"cell": "gae_lambda=0.95", "metrics": {"success_rate": {"mean": 0.6}, "median_return": {"mean": -88.0}}},
        ...     {"cell": "gae_lambda=1.0", "metrics": {"success_rate": {"mean": 0.6}, "median_return": {"mean": -76.0}}},
        ... ]
        >>> pick_cell(no_archive)["cell"]
        'gae_lambda=1.0'
    """
    if not rows:
        raise ValueError("rows: no cell has a finished run")
    return max(rows, key=lambda r: tuple(_mean(r, metric) for metric in PICK_ORDER))


def _mean_std(cell: Mapping[str, float] | None, digits: int) -> str:
    if cell is None or math.isnan(cell["mean"]):
        return "n/a"
    return f"{cell['mean']:.{digits}f} ± {cell['std']:.{digits}f}"


def choice_table(choices: Mapping[str, Mapping[str, Any]], env: str) -> str:
    """Markdown: every method's cells with mean success and QD-score, and which one each method gets.

    Args:
        choices: ``{method: {"picked": cell name, "rows": its cells}}``.
        env: the task, named in the caption.

    Examples:
        >>> rows = [{"cell": "gae_lambda=1.0", "seeds": [100, 101],
        ...          "metrics": {"success_rate": {"mean": 0.2, "std": 0.28}, "median_return": {"mean": -1.0, "std": 0.0}}}]
        >>> print(choice_table({"DvD-PPO": {"picked": "gae_lambda=1.0", "rows": rows}}, "maze").splitlines()[2])
        | DvD-PPO | gae_lambda=1.0 | 100, 101 | 0.20 ± 0.28 | n/a | -1.0 ± 0.0 | yes |
    """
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
