"""The results page, ``benchmarks/results/README.md``: per task, the comparison of HTSE with its baselines.

For every task with a ``compare_<task>/compare.json`` (written by ``benchmarks/compare.py``) the page
shows the commit and command the runs came from, the table, which differences from each baseline are
significant at 5% (and which are not) in words, and the two figures; a task without one says so. The
page is written from the files, so it changes with the results and never by hand:

    python benchmarks/results_page.py
    python benchmarks/results_page.py --results benchmarks/results --tasks point maze intersection
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_htse.comparison import comparison_section, front_page_table

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("point", "maze", "intersection")
README_MARKERS = ("<!-- results:start -->", "<!-- results:end -->")


def update_readme(readme: Path, block: str) -> bool:
    """Put ``block`` between the README's results markers; False (and nothing written) without the markers."""
    text = readme.read_text()
    start, end = README_MARKERS
    if start not in text or end not in text:
        return False
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{start}\n{block}{end}{tail}")
    return True


def write_results_page(results: Path, tasks: tuple[str, ...] = TASKS) -> Path:
    """Write ``results/README.md`` from ``results/compare_<task>/`` for each task; returns its path."""
    sections = [comparison_section(results / f"compare_{task}", task, relative_to=results) for task in tasks]
    page = results / "README.md"
    page.write_text(
        "# Results: HTSE against DvD-PPO and QD-PPO\n\n"
        "Written by `python benchmarks/results_page.py` from the comparisons below (each made by "
        "`benchmarks/compare.py`: the same population budget for every method, seeds 0-4 when complete, the final "
        "evaluation of each run; mean and 95% bootstrap interval over seeds). How the settings were "
        "chosen (the GAE-lambda sweeps on tuning seeds) and what was tried on MAZE: "
        "[docs/results.md](../../docs/results.md).\n\n" + "\n".join(sections)
    )
    return page


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--results", type=Path, default=ROOT / "benchmarks" / "results", help="results folder"
    )
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks, in page order")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md", help="front page to update")
    args = parser.parse_args(argv)
    if not args.results.is_dir():
        raise SystemExit(f"--results: {args.results} is not a folder")
    print(f"wrote {write_results_page(args.results, tuple(args.tasks))}")
    first = args.results / f"compare_{args.tasks[0]}" / "compare.json"
    if first.exists():
        record = json.loads(first.read_text())
        block = (
            front_page_table(record, args.tasks[0])
            + f"\nFinal evaluation of each run, mean [95% bootstrap interval] over seeds; p: permutation test of "
            f"the difference from HTSE. Runs at commit `{record.get('commit', 'unknown')}`; every task, the "
            "figures and what is significant: [benchmarks/results/](benchmarks/results/README.md).\n"
        )
        if update_readme(args.readme, block):
            print(f"updated the results table of {args.readme}")


if __name__ == "__main__":
    main()
