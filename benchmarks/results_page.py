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
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("point", "maze", "intersection")
#: what each tested metric is called in the page's sentences
METRIC_NAMES = {
    "success_rate": "success rate",
    "routes_successful": "route classes among successful agents",
    "qd_score": "QD-score",
}
README_MARKERS = ("<!-- results:start -->", "<!-- results:end -->")
#: the front page's columns: (compare.json key, heading, digits)
FRONT_COLUMNS = (
    ("success_rate", "agents at the goal", 2),
    ("routes_successful", "route classes among them", 1),
    ("qd_score", "QD-score", 0),
)
FIGURES = (
    ("median_agent_curve.png", "median-agent return over training, median over seeds and its 95% interval"),
    ("best5_trajectories.png", "the best five agents of one seed, each method side by side"),
)


def significance_sentences(tests: list[dict[str, Any]]) -> list[str]:
    """One line per baseline: the metrics where HTSE differs significantly (5%) and those where it does not.

    Examples:
        >>> tests = [
        ...     {"metric": "success_rate", "baseline": "QD-PPO", "htse": 0.6, "other": 0.2,
        ...      "difference": 0.4, "p_value": 0.008, "significant": True, "seeds": [5, 5]},
        ...     {"metric": "qd_score", "baseline": "QD-PPO", "htse": 10.0, "other": 12.0,
        ...      "difference": -2.0, "p_value": 0.5, "significant": False, "seeds": [5, 5]},
        ... ]
        >>> print(significance_sentences(tests)[0])
        - against QD-PPO (5 and 5 seeds): significant: success rate higher (0.6 vs 0.2, p = 0.008); not significant: QD-score (10 vs 12, p = 0.500)
    """
    lines = []
    for baseline in dict.fromkeys(t["baseline"] for t in tests):
        mine = [t for t in tests if t["baseline"] == baseline]
        parts = []
        for significant in (True, False):
            chosen = [t for t in mine if bool(t["significant"]) == significant]
            if not chosen:
                continue
            cells = [
                f"{METRIC_NAMES.get(t['metric'], t['metric'])}"
                + (f" {'higher' if t['difference'] > 0 else 'lower'}" if significant else "")
                + f" ({t['htse']:.3g} vs {t['other']:.3g}, p = {t['p_value']:.3f})"
                for t in chosen
            ]
            parts.append(("significant: " if significant else "not significant: ") + ", ".join(cells))
        seeds = mine[0]["seeds"]
        lines.append(f"- against {baseline} ({seeds[0]} and {seeds[1]} seeds): " + "; ".join(parts))
    return lines


def task_section(folder: Path, task: str, *, relative_to: Path) -> str:
    """The page's section for one task, from ``folder`` (a ``compare.py`` output folder)."""
    title = f"## {task.upper() if task in ('point', 'maze') else task.capitalize()}\n\n"
    record_path = folder / "compare.json"
    if not record_path.exists():
        return (
            title + "No comparison at today's code yet (`python benchmarks/compare.py --env " + task + "`).\n"
        )
    record = json.loads(record_path.read_text())
    seeds = {row["method"]: len(row["seeds"]) for row in record["results"]}
    where = folder.relative_to(relative_to)
    lines = [
        title
        + f"Runs at commit `{record.get('commit', 'unknown')}`, "
        + ", ".join(f"{m}: {n} seeds" for m, n in seeds.items())
        + f"; made by `{record.get('command', 'python benchmarks/compare.py')}` "
        + f"(run folders, without checkpoints: [`{where}/runs/`]({where}/runs)).\n",
    ]
    tests = record.get("tests") or []
    if tests:
        lines.append(
            "HTSE against each baseline, two-sided permutation test of the difference in means over seeds:\n"
        )
        lines.append("\n".join(significance_sentences(tests)) + "\n")
    table = folder / "table.md"
    if table.exists():
        lines.append(table.read_text().strip() + "\n")
    for name, caption in FIGURES:
        if (folder / name).exists():
            lines.append(f"![{caption}]({where}/{name})\n\n*{caption}*\n")
    return "\n".join(lines)


def _cell(cell: dict[str, float] | None, digits: int) -> str:
    if not cell:
        return "n/a"
    return f"{cell['mean']:.{digits}f} [{cell['low']:.{digits}f}, {cell['high']:.{digits}f}]"


def front_page_table(record: dict[str, Any], task: str) -> str:
    """The README's table: per method, success, successful route classes and QD-score (mean [95% interval]),
    each baseline's cell with the p-value of its difference from HTSE.

    Examples:
        >>> row = lambda m, s: {"method": m, "seeds": [0, 1], "success_rate": {"mean": s, "low": s - .1, "high": s + .1},
        ...                     "routes_successful": None, "qd_score": None}
        >>> record = {"commit": "abc1234", "results": [row("HTSE", 0.6), row("QD-PPO", 0.2)],
        ...           "tests": [{"metric": "success_rate", "baseline": "QD-PPO", "p_value": 0.03, "significant": True}]}
        >>> print(front_page_table(record, "point").splitlines()[3])
        | QD-PPO | 2 | 0.20 [0.10, 0.30] (p = 0.030) | n/a | n/a |
    """
    tests = {(t["baseline"], t["metric"]): t for t in record.get("tests") or []}
    lines = [
        f"| {task.upper()}, method | seeds | " + " | ".join(h for _, h, _ in FRONT_COLUMNS) + " |",
        "|---" * (2 + len(FRONT_COLUMNS)) + "|",
    ]
    for row in record["results"]:
        cells = []
        for key, _, digits in FRONT_COLUMNS:
            cell = _cell(row.get(key), digits)
            test = tests.get((row["method"], key))
            if test is not None and cell != "n/a":
                cell += f" (p = {test['p_value']:.3f})"
            cells.append(cell)
        lines.append(f"| {row['method']} | {len(row['seeds'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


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
    sections = [task_section(results / f"compare_{task}", task, relative_to=results) for task in tasks]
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
