"""What each piece of HTSE brings: HTSE at its defaults against itself with one piece replaced.

The variants (``torchrl_htse.comparison.ABLATIONS``): the DPP selection against the K best returns
(``top-return-K``) and K agents at random (``random-K``); the embedding model without the contrastive term
(``no-contrastive``, alpha = 0); a uniformly random data policy in place of the novelty search
(``random-data``). Each seed of each variant is one run of ``recipes/htse_point.py`` at the task's budget, run
as a :mod:`torchrl_htse.study` (resumable: finished runs are skipped, started ones resumed), in

    <out-dir>/runs/<variant>/seed<s>/<recipe>-<time>/

``--reference DIR`` takes the ``HTSE`` runs of a comparison (``benchmarks/compare.py``'s folder, same budget)
instead of running them again. Then it writes ``table.md`` and ``ablations.json``: each variant's trained
population (mean and 95% bootstrap interval over seeds) and a permutation test of HTSE against each variant.

    python benchmarks/ablations.py --env maze --seeds 3 --jobs 2 --reference benchmarks/results/compare_maze
    python benchmarks/ablations.py --env point --table-only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.comparison import (
    ABLATION_SEEDS,
    ABLATIONS,
    HTSE_FIELDS,
    SHARED_FIELDS,
    ablation_markdown,
    ablation_specs,
    comparison_rows,
    load_comparison,
    load_method,
    run_commits,
    significance_rows,
)
from torchrl_htse.study import add_study_arguments

ROOT = Path(__file__).resolve().parents[1]
#: the budget's fields a flag can set (every variant gets the same)
BUDGET_FIELDS = (*SHARED_FIELDS, *HTSE_FIELDS, "checkpoint_interval")


def read_results(out_dir: Path, reference: Path | None, seeds: int) -> dict:
    """Every finished run of the study, with the reference comparison's HTSE seeds where given."""
    results = load_comparison(out_dir, methods=ABLATIONS) if (out_dir / "runs").exists() else {}
    if reference is not None:
        htse = {s: r for s, r in load_method(reference, "HTSE").items() if s < seeds}
        results = {"HTSE": htse, **{k: v for k, v in results.items() if k != "HTSE"}}
        budgets = {str({k: r["config"].get(k) for k in SHARED_FIELDS}) for runs in results.values() for r in runs.values()}  # fmt: skip
        if len(budgets) > 1:
            raise SystemExit(
                f"error: the reference's HTSE runs have another budget than the ablations': {budgets}"
            )
    return results


def aggregate(out_dir: Path, env: str, reference: Path | None, seeds: int, jobs: int) -> None:
    results = read_results(out_dir, reference, seeds)
    if not any(results.values()):
        raise SystemExit(f"error: no finished run under {out_dir / 'runs'}")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "table.md").write_text(ablation_markdown(results, env, jobs))
    print(f"wrote {out_dir / 'table.md'}")
    commits = run_commits(results)
    write_results(
        out_dir / "ablations.json",
        "ablations",
        comparison_rows(results),
        commit=None if commits == ["unknown"] else ", ".join(commits),
        env=env,
        variants=ABLATIONS,
        reference=None if reference is None else str(reference),
        tests=significance_rows(results, reference="HTSE"),
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="point", help="task (default: point)")
    parser.add_argument("--seeds", type=int, default=ABLATION_SEEDS, help=f"seeds 0 .. seeds-1 (default: {ABLATION_SEEDS})")  # fmt: skip
    parser.add_argument("--variants", nargs="+", default=list(ABLATIONS), choices=list(ABLATIONS))
    parser.add_argument(
        "--reference", type=Path, default=None, help="a comparison folder whose HTSE runs to use"
    )
    parser.add_argument(
        "--out-dir", type=Path, default=None, help="default: benchmarks/results/ablations_<env>"
    )
    parser.add_argument("--table-only", action="store_true", help="only aggregate the finished runs")
    group = parser.add_argument_group("budget (default: the HTSE recipe's on the task)")
    for name in BUDGET_FIELDS:
        group.add_argument(f"--{name.replace('_', '-')}", type=int, default=None)
    add_study_arguments(parser)
    args = parser.parse_args(argv)
    budget = {k: getattr(args, k) for k in BUDGET_FIELDS if getattr(args, k) is not None}
    out_dir = args.out_dir or ROOT / "benchmarks" / "results" / f"ablations_{args.env}"
    if not args.table_only:
        variants = [v for v in args.variants if not (v == "HTSE" and args.reference is not None)]
        report = run_or_exit(
            lambda: ablation_specs(
                args.env, args.seeds, variants, out_dir, recipes=ROOT / "recipes", budget=budget
            ),
            args,
            ROOT,
        )
        exit_on_failed_runs(
            report, lambda: aggregate(out_dir, args.env, args.reference, args.seeds, args.jobs)
        )
    aggregate(out_dir, args.env, args.reference, args.seeds, getattr(args, "jobs", 1))


if __name__ == "__main__":
    main()
