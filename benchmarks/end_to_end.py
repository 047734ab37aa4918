"""A recipe's default run end to end: where its time goes, stage by stage, and what it found.

Runs ``recipes/<recipe>.py --seed S`` for each ``--seeds`` (one after the other, alone on the machine
for the times to mean anything) and reads each run's ``summary.json``: the wall seconds per part
(``seconds``: the data policy, the embedding model's fit, collection, PPO updates, evaluations,
selections, and the process's total) and the final population (success rate, successful routes,
median return). ``--from-runs DIR ...`` reads finished run directories instead of running.

Prints a table and writes ``benchmarks/results/end_to_end_<task>.json`` with the task's goal
(:data:`GOALS`: the default POINT run in at most 5 minutes on 2 cores, a full HTSE run on ant_omni in 45). ``--busy`` runs the first seed alone and then two
copies of it at once, as two users of one machine would, and writes each part's time together over alone
to ``benchmarks/results/end_to_end_<task>_busy.json`` (the goal: at most 2.2x).

Run: ``python benchmarks/end_to_end.py [--recipe htse_point] [--env point] [--seeds 0 1 2] [--busy]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _results import ROOT, write_results

from torchrl_htse._cores import usable_cores

RESULTS = Path(__file__).parent / "results"
PARTS = ("data", "embedding", "collect", "update", "evaluate", "selection")
#: the speed goal of a task's default run, alone on 2 cores
GOALS = {
    "point": "the default run in at most 5 minutes on 2 cores",
    "ant_omni": "a full HTSE run in at most 45 minutes on 2 cores",
}


def start_recipe(recipe: str, env: str, seed: int, folder: Path, extra: list[str]) -> subprocess.Popen:
    """Starts the recipe in its own process, writing its run directory under ``folder``."""
    command = [sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), "--env", env, "--seed", str(seed)]
    command += ["--runs", str(folder), "--no-progress", *extra]
    return subprocess.Popen(command)


def finished_run(process: subprocess.Popen, folder: Path) -> Path:
    """Waits for a recipe started by :func:`start_recipe`; returns its run directory."""
    if process.wait() != 0:
        raise RuntimeError(f"{' '.join(map(str, process.args))} failed with exit code {process.returncode}")
    (run_dir,) = [p for p in folder.iterdir() if (p / "summary.json").exists()]
    return run_dir


def run_recipe(recipe: str, env: str, seed: int, runs: Path, extra: list[str]) -> Path:
    """Runs the recipe once; returns its run directory."""
    folder = runs / f"seed{seed}"
    return finished_run(start_recipe(recipe, env, seed, folder, extra), folder)


def busy_rows(recipe: str, env: str, seed: int, runs: Path, extra: list[str]) -> tuple[list[dict], dict]:
    """The recipe alone, then two copies of it at once: their rows and each part's time together over alone."""
    alone = row_of(run_recipe(recipe, env, seed, runs / "alone", extra))
    folders = [runs / "together" / f"copy{i}" for i in (0, 1)]
    processes = [start_recipe(recipe, env, seed, folder, extra) for folder in folders]
    together = [row_of(finished_run(p, f)) for p, f in zip(processes, folders, strict=True)]
    rows = [{"mode": "alone", **alone}] + [
        {"mode": f"together, copy {i}", **r} for i, r in enumerate(together)
    ]
    ratios = {}
    for part in (*PARTS, "total"):
        key = f"{part}_s"
        if alone.get(key):
            ratios[part] = max(r[key] for r in together) / alone[key]
    return rows, ratios


def row_of(run_dir: Path) -> dict:
    """One table row from a finished run directory."""
    summary = json.loads((run_dir / "summary.json").read_text())
    config = json.loads((run_dir / "config.json").read_text())
    seconds = summary.get("seconds")
    if seconds is None:
        raise ValueError(f"{run_dir}: summary.json has no 'seconds' (a run from before they were recorded)")
    final = summary["final"]
    row = {"task": summary["task"], "seed": config["seed"], "train_threads": config.get("train_threads")}
    row.update({f"{part}_s": seconds.get(part) for part in PARTS})
    row["total_s"] = seconds["total"]
    row["total_min"] = seconds["total"] / 60
    row.update(
        {
            "success_rate": final.get("success_rate"),
            "routes_successful": final.get("routes_successful"),
            "median_return": final["median_return"],
        }
    )
    archive = ("qd_score", "coverage")  # a task with an archive
    row.update({key: final[key] for key in archive if key in final})
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="htse_point", help="a recipe of recipes/ (without .py)")
    parser.add_argument("--env", default="point")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--from-runs", type=Path, nargs="+", default=None, help="finished run directories")
    parser.add_argument("--out", type=Path, default=None, help="default: results/end_to_end_<env>.json")
    parser.add_argument(
        "--commit", default=None, help="with --from-runs: the commit they ran at (default: now)"
    )
    parser.add_argument(
        "--busy",
        action="store_true",
        help="the first seed alone, then two copies of it at once: writes results/end_to_end_<env>_busy.json "
        "with each part's time together over alone (goal: at most 2.2)",
    )
    args, extra = parser.parse_known_args()
    if args.busy:
        runs = Path(tempfile.mkdtemp(prefix="end_to_end-busy-"))
        rows, ratios = busy_rows(args.recipe, args.env, args.seeds[0], runs, extra)
        for part, ratio in ratios.items():
            print(f"{part:>10}: {ratio:.2f}x its time alone with a second copy running")
        write_results(
            args.out or RESULTS / f"end_to_end_{args.env}_busy.json", "end_to_end_busy", rows,
            recipe=args.recipe, env=args.env, cores=usable_cores(), extra_args=extra,
            goal="every part at most 2.2x its time alone", together_over_alone=ratios,
        )  # fmt: skip
        return
    if args.from_runs:
        run_dirs = list(args.from_runs)
    else:
        runs = Path(tempfile.mkdtemp(prefix="end_to_end-"))
        run_dirs = [run_recipe(args.recipe, args.env, seed, runs, extra) for seed in args.seeds]
    rows = [row_of(run_dir) for run_dir in run_dirs]
    print(f"{'seed':>4} " + " ".join(f"{p:>9}" for p in (*PARTS, "total")) + "  success  routes")
    for row in rows:
        parts = " ".join(f"{row[f'{p}_s'] or 0:>9.1f}" for p in (*PARTS, "total"))
        print(f"{row['seed']:>4} {parts}  {row['success_rate']!s:>7}  {row['routes_successful']!s:>6}")
    out = args.out or RESULTS / f"end_to_end_{args.env}.json"
    write_results(
        out, "end_to_end", rows, commit=args.commit, recipe=args.recipe, env=args.env, cores=usable_cores(),
        **({"goal": GOALS[args.env]} if args.env in GOALS else {}),
    )  # fmt: skip


if __name__ == "__main__":
    main()
