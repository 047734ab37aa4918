"""DPP replay against uniform and prioritized replay in SAC: seeds per task, a table with tests, and a figure.

For each task and each replay (``uniform``, ``prioritized``, ``dpp``), every seed is one run of
``recipes/sac_dpp_replay.py`` (everything but ``--replay`` equal), run as a :mod:`torchrl_htse.study`
(resumable: finished runs are skipped, started ones resumed, failed ones retried) in

    <out-dir>/<task>/<replay>/seed<k>/<run>/     (the run directory: summary.json, eval.csv, ...)

Then it writes ``<out-dir>/table.md`` and ``<out-dir>/dpp_replay.json``: per task and replay, the final
deterministic evaluation's return and success rate (where the task has one), mean over seeds with the 95%
percentile-bootstrap interval, each against uniform replay by an exact permutation test; the replayed states'
coverage (``replay_coverage``, where the task has an arena) and the wall time. ``<out-dir>/curves.png``: the
median over seeds of each replay's evaluation return, one panel per task.

Tune on seeds 100-101 only, each replay equally (flags after ``--`` go to every run):

    python benchmarks/dpp_replay.py --seeds 5 --jobs 2
    python benchmarks/dpp_replay.py --tasks point --replays dpp --seeds 2 --first-seed 100 \\
        --out-dir runs/dpp_tuning/theta0.3 -- --dpp-theta 0.3
    python benchmarks/dpp_replay.py --table-only
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.study import (
    RunSpec,
    add_study_arguments,
    bootstrap_mean_interval,
    find_run,
    permutation_test,
)

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "sac_dpp_replay.py"
OUT = ROOT / "benchmarks" / "results" / "dpp_replay"
REPLAYS: tuple[str, ...] = ("uniform", "prioritized", "dpp")
#: the tasks measured by default, with the flags each needs: POINT's deceptive reward, MAZE, and a gymnasium
#: task nobody here wrote (Pendulum: 200 steps, no MuJoCo, fits the budget)
TASKS: dict[str, tuple[str, ...]] = {
    "point": ("--dpp-key", "next.position"),
    "maze": ("--dpp-key", "next.position"),
    "gym:Pendulum-v1": ("--position-key", "observation"),
}
METRICS: tuple[str, ...] = ("return", "success_rate")


def task_folder(task: str) -> str:
    """The folder name of a task (``gym:Pendulum-v1`` -> ``gym-Pendulum-v1``)."""
    return task.replace(":", "-").replace("/", "-")


def seed_folder(out_dir: Path, task: str, replay: str, seed: int) -> Path:
    """``<out-dir>/<task>/<replay>/seed<k>``.

    Examples:
        >>> seed_folder(Path("out"), "gym:Pendulum-v1", "dpp", 3).as_posix()
        'out/gym-Pendulum-v1/dpp/seed3'
    """
    return Path(out_dir) / task_folder(task) / replay / f"seed{seed}"


def specs(
    out_dir: Path, tasks: list[str], replays: list[str], seeds: list[int], extra: list[str]
) -> list[RunSpec]:
    """One run per (task, replay, seed), everything but ``--replay`` equal."""
    runs = []
    for task in tasks:
        for replay in replays:
            for seed in seeds:
                flags = ("--env", task, *TASKS.get(task, ()), "--replay", replay, "--seed", str(seed), *extra)
                runs.append(
                    RunSpec(
                        f"{task} {replay} seed {seed}",
                        RECIPE,
                        seed_folder(out_dir, task, replay, seed),
                        args=flags,
                        expect={"replay": replay, "seed": seed, "env": task},
                    )
                )
    return runs


def load(out_dir: Path, task: str, replay: str) -> dict[int, dict[str, Any]]:
    """Every finished seed of (task, replay): its summary, evaluation curve and wall time, by seed."""
    runs = {}
    for folder in sorted((Path(out_dir) / task_folder(task) / replay).glob("seed*")):
        run = find_run(folder)
        if run is None or not (run / "summary.json").exists():
            continue
        with open(run / "eval.csv", newline="") as f:
            curve = [(int(float(r["iteration"])), float(r["eval/return"])) for r in csv.DictReader(f)]
        wall = folder / "wall_time.json"
        summary = json.loads((run / "summary.json").read_text())
        runs[int(folder.name.removeprefix("seed"))] = {
            "summary": summary,
            "curve": curve,
            "wall_time_s": json.loads(wall.read_text())["wall_time_s"] if wall.exists() else None,
        }
    return runs


def rows(out_dir: Path, tasks: list[str], replays: list[str]) -> list[dict[str, Any]]:
    """Per task and replay: each metric's mean, interval and per-seed values, and its test against uniform."""
    out = []
    for task in tasks:
        uniform = load(out_dir, task, "uniform")
        for replay in replays:
            runs = load(out_dir, task, replay)
            if not runs:
                continue
            row: dict[str, Any] = {"task": task, "replay": replay, "seeds": sorted(runs)}
            for metric in METRICS:
                values = [r["summary"]["final"].get(metric) for r in runs.values()]
                if any(v is None for v in values):
                    continue
                low, high = bootstrap_mean_interval(values)
                row[metric] = {"mean": statistics.fmean(values), "low": low, "high": high, "values": values}
                if replay != "uniform" and uniform:
                    base = [r["summary"]["final"][metric] for r in uniform.values()]
                    row[metric]["p_vs_uniform"] = permutation_test(values, base)
            coverage = [r["summary"].get("replay_coverage") for r in runs.values()]
            row["replay_coverage"] = None if None in coverage else statistics.fmean(coverage)
            walls = [r["wall_time_s"] for r in runs.values() if r["wall_time_s"] is not None]
            row["wall_time_s"] = statistics.fmean(walls) if walls else None
            out.append(row)
    return out


def _cell(entry: dict[str, Any] | None, digits: int) -> str:
    if entry is None:
        return "-"
    text = f"{entry['mean']:.{digits}f} [{entry['low']:.{digits}f}, {entry['high']:.{digits}f}]"
    if "p_vs_uniform" in entry:
        p = entry["p_vs_uniform"]
        text += f", **p = {p:.3f}**" if p < 0.05 else f", p = {p:.3f}"
    return text


def markdown(table: list[dict[str, Any]]) -> str:
    """The table of :func:`rows`, one line per task and replay."""
    lines = [
        "| task | replay | seeds | final return | success rate | replayed coverage | wall time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in table:
        coverage = "-" if row["replay_coverage"] is None else f"{row['replay_coverage']:.3f}"
        wall = "-" if row["wall_time_s"] is None else f"{row['wall_time_s']:.0f}"
        lines.append(
            f"| {row['task']} | {row['replay']} | {len(row['seeds'])} | {_cell(row.get('return'), 1)} | "
            f"{_cell(row.get('success_rate'), 2)} | {coverage} | {wall} |"
        )
    return (
        "\n".join(lines)
        + "\n\nFinal deterministic evaluation of each run, mean over seeds [95% percentile-bootstrap interval]; p: "
        "two-sided exact permutation test against uniform replay. Replayed coverage: the share of a 10 x 10 grid "
        "over the task's arena that each iteration's replayed positions fall in, mean over iterations and seeds.\n"
    )


def figure(out_dir: Path, tasks: list[str], replays: list[str]) -> Path:
    """``curves.png``: per task, the median over seeds of each replay's evaluation return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_htse.plotting import save_figure

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.5), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for replay in replays:
            runs = load(out_dir, task, replay)
            if not runs:
                continue
            iterations = sorted({i for r in runs.values() for i, _ in r["curve"]})
            median = [
                statistics.median(v for r in runs.values() for i, v in r["curve"] if i == it)
                for it in iterations
            ]
            ax.plot(iterations, median, label=f"{replay} ({len(runs)} seeds)")
        ax.set(title=task, xlabel="iteration", ylabel="evaluation return (median over seeds)")
        ax.legend(fontsize=8)
    path = Path(out_dir) / "curves.png"
    save_figure(fig, path)
    return path


def aggregate(out_dir: Path, tasks: list[str], replays: list[str]) -> None:
    table = rows(out_dir, tasks, replays)
    if not table:
        raise SystemExit(f"error: no finished run under {out_dir}")
    (out_dir / "table.md").write_text(markdown(table))
    print(f"wrote {out_dir / 'table.md'} and {figure(out_dir, tasks, replays)}")
    commits = sorted(
        {
            json.loads((find_run(f) / "summary.json").read_text()).get("commit", "unknown")
            for t in tasks
            for r in replays
            for f in (out_dir / task_folder(t) / r).glob("seed*")
            if find_run(f) is not None and (find_run(f) / "summary.json").exists()
        }
    )
    write_results(
        out_dir / "dpp_replay.json", "dpp_replay", table, commit=", ".join(commits) or None, tasks=tasks
    )


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks", nargs="+", default=list(TASKS), help="tasks (default: point, maze, Pendulum)"
    )
    parser.add_argument("--replays", nargs="+", default=list(REPLAYS), choices=REPLAYS)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per task and replay")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed (tuning: 100)")
    parser.add_argument("--out-dir", type=Path, default=OUT, help="where the runs and the table go")
    parser.add_argument("--table-only", action="store_true", help="only aggregate the finished runs")
    add_study_arguments(parser)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"error: --seeds must be >= 1, got {args.seeds}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    if not args.table_only:
        report = run_or_exit(lambda: specs(args.out_dir, args.tasks, args.replays, seeds, extra), args, ROOT)
        exit_on_failed_runs(report, lambda: aggregate(args.out_dir, args.tasks, args.replays))
    aggregate(args.out_dir, args.tasks, args.replays)


if __name__ == "__main__":
    main()
