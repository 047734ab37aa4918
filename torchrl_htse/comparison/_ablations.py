"""What each piece of HTSE brings: the method at its defaults against itself with one piece replaced.

An ablation study runs the HTSE recipe once per variant and seed (``benchmarks/ablations.py``), one folder per
run under ``<out_dir>/runs/<variant>/seed<s>/`` like a comparison's, so the comparison's readers, rows and
tests serve it: :func:`~torchrl_htse.comparison.load_comparison` with ``methods=ABLATIONS`` reads it back.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_htse.study import RunSpec

from ._runs import RECIPES, Results, htse_budget, recipe_specs
from ._tables import comparison_rows, comparison_table, significance_rows, significance_table

#: each variant and the config fields it changes; ``HTSE`` (the method at its defaults) is the reference
ABLATIONS: dict[str, dict[str, Any]] = {
    "HTSE": {},
    "top-return-K": {"selection": "top_return"},  # the K best returns instead of the DPP
    "random-K": {"selection": "random"},  # K agents at random instead of the DPP
    "no-contrastive": {"alpha": 0.0},  # the embedding model without Eq. (2)'s similarity constraint
    "random-data": {"data_policy": "random"},  # uniformly random data instead of the novelty search
}
#: the seeds of an ablation study: ``0 .. ABLATION_SEEDS - 1``
ABLATION_SEEDS = 3


def ablation_specs(
    env: str,
    seeds: int,
    variants: Iterable[str],
    out_dir: Path,
    *,
    recipes: Path,
    budget: Mapping[str, Any] | None = None,
    task_options: Mapping[str, Any] | None = None,
) -> list[RunSpec]:
    """Every (variant, seed) run, seed by seed: the HTSE recipe at ``env``'s budget
    (:func:`~torchrl_htse.comparison.htse_budget`, with ``budget``'s fields over it) and defaults, with the
    variant's fields (:data:`ABLATIONS`) over them.

    Raises:
        ValueError: naming ``variants`` for one that is not in :data:`ABLATIONS`.

    Examples:
        >>> specs = ablation_specs("point", 1, ["random-K"], Path("ablations_point"), recipes=Path("recipes"))
        >>> specs[0].folder.parts[-3:], specs[0].args[-2:]
        (('runs', 'random-K', 'seed0'), ('--selection', 'random'))
    """
    variants = list(variants)
    unknown = [v for v in variants if v not in ABLATIONS]
    if unknown:
        raise ValueError(f"variants: {unknown} are not ablations ({list(ABLATIONS)})")
    budget = {**htse_budget(env, task_options), **(budget or {})}
    script = Path(recipes) / RECIPES["HTSE"]
    runs = {v: (script, {**budget, **fields}) for v, fields in ABLATIONS.items() if v in variants}
    return recipe_specs(env, seeds, runs, out_dir, task_options=task_options)


def ablation_markdown(results: Results, env: str, jobs: int = 1, tested: Sequence[str] | None = None) -> str:
    """An ablation study's ``table.md``: each variant's trained population over seeds
    (:func:`~torchrl_htse.comparison.comparison_table`), then every variant tested against ``HTSE``.

    Examples:
        >>> run = lambda rate: {"summary": {"final": {"success_rate": rate}}, "config": {},
        ...                     "wall_time_s": 1.0, "process_wall_time": True, "ppo_frames": 10, "data_frames": 0}
        >>> results = {"HTSE": {s: run(0.8) for s in range(3)}, "random-K": {s: run(0.2) for s in range(3)}}
        >>> text = ablation_markdown(results, "maze")
        >>> [line for line in text.splitlines() if line.startswith("| success_rate")]
        ['| success_rate | 0.8 | random-K 0.2 | +0.6 | 0.100 | no |']
    """
    rows = comparison_rows(results)
    tests = significance_rows(results, reference="HTSE")
    lines = [
        comparison_table(rows, env, jobs),
        "\nEach variant is HTSE at its defaults with one piece replaced: "
        + "; ".join(
            f"{v}: {', '.join(f'{k} = {x}' for k, x in f.items())}"
            for v, f in ABLATIONS.items()
            if f and results.get(v)
        )
        + ".\n",
    ]
    if tests:
        lines += [
            "\nHTSE against each variant: two-sided permutation test of the difference in means over seeds "
            "(every split of the pooled runs; with 3 seeds each the smallest p is 0.1).\n",
            significance_table(tests),
        ]
    return "\n".join(lines)
