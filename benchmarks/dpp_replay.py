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

Tuning, equal for every replay (``--tune``): two values of each replay's own knob (:data:`TUNING`: PER's
priority exponent, the DPP's theta, and for uniform replay, which has no knob, the learning rate) on seeds
100 and 101, every task, in ``<out-dir>/tuning/<replay>/<field>=<value>/`` (each one such out-dir); per task
and replay the cell with the highest mean success rate, then mean return, is picked into
``tuning/choice.json`` / ``choice.md``, and the seeds' runs take the picked flags from there (``--choice``).
Flags after ``--`` go to every run:

    python benchmarks/dpp_replay.py --tune --jobs 2
    python benchmarks/dpp_replay.py --seeds 5 --jobs 2
    python benchmarks/dpp_replay.py --table-only
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import shutil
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
#: the published study's ``curves.png`` as the docs show it (``docs/dpp.md``)
DOCS_FIGURE = ROOT / "docs" / "img" / "dpp_replay_curves.png"
REPLAYS: tuple[str, ...] = ("uniform", "prioritized", "dpp")
#: the tasks measured by default, with the flags each needs: POINT's deceptive reward, MAZE, and a gymnasium
#: task nobody here wrote (Pendulum: 200 steps, no MuJoCo, fits the budget)
TASKS: dict[str, tuple[str, ...]] = {
    "point": ("--dpp-key", "next.position"),
    "maze": ("--dpp-key", "next.position"),
    "gym:Pendulum-v1": ("--position-key", "observation"),
}
METRICS: tuple[str, ...] = ("return", "success_rate")
#: the equal tuning: per replay its own knob (a config field of the recipe) and the two values tried
TUNING: dict[str, tuple[str, tuple[str, ...]]] = {
    "uniform": ("lr", ("0.0003", "0.001")),
    "prioritized": ("per_alpha", ("0.6", "1.0")),
    "dpp": ("dpp_theta", ("0.5", "0.8")),
}
TUNING_SEEDS: tuple[int, ...] = (100, 101)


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
    out_dir: Path,
    tasks: list[str],
    replays: list[str],
    seeds: list[int],
    extra: list[str],
    tuned: dict[str, dict[str, list[str]]] | None = None,
) -> list[RunSpec]:
    """One run per (task, replay, seed), everything but ``--replay`` (and its ``tuned[task][replay]`` flags) equal."""
    runs = []
    for task in tasks:
        for replay in replays:
            picked = (tuned or {}).get(task, {}).get(replay, [])
            for seed in seeds:
                flags = (
                    "--env", task, *TASKS.get(task, ()), "--replay", replay, "--seed", str(seed), *picked, *extra,
                )  # fmt: skip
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


def tuning_cells(replays: list[str]) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(replay, cell, flags)`` of every tuning cell, two per replay.

    Examples:
        >>> tuning_cells(["dpp"])
        [('dpp', 'dpp_theta=0.5', ('--dpp-theta', '0.5')), ('dpp', 'dpp_theta=0.8', ('--dpp-theta', '0.8'))]
    """
    cells = []
    for replay in replays:
        field, values = TUNING[replay]
        cells += [(replay, f"{field}={v}", (f"--{field.replace('_', '-')}", v)) for v in values]
    return cells


def tuning_specs(tuning_dir: Path, tasks: list[str], replays: list[str], extra: list[str]) -> list[RunSpec]:
    """Every tuning cell on every task and tuning seed: ``<tuning-dir>/<replay>/<cell>/<task>/<replay>/seed<k>``."""
    runs = []
    for replay, cell, flags in tuning_cells(replays):
        cell_runs = specs(
            Path(tuning_dir) / replay / cell, tasks, [replay], list(TUNING_SEEDS), [*flags, *extra]
        )
        runs += [dataclasses.replace(r, name=f"{r.name} {cell}") for r in cell_runs]
    return runs


def tuning_choice(tuning_dir: Path, tasks: list[str], replays: list[str]) -> dict[str, dict[str, Any]]:
    """Per task and replay: every finished cell's means over the tuning seeds, and the pick (highest mean
    success rate, then mean return; a cell with fewer finished seeds than another is not picked)."""
    choice: dict[str, dict[str, Any]] = {}
    for task in tasks:
        for replay in replays:
            cells = []
            for _, cell, flags in tuning_cells([replay]):
                table = rows(Path(tuning_dir) / replay / cell, [task], [replay])
                if not table:
                    continue
                row = table[0]
                means = {m: row[m]["mean"] for m in METRICS if m in row}
                cells.append({"cell": cell, "flags": list(flags), "seeds": row["seeds"], **means})
            if not cells:
                continue
            most = max(len(c["seeds"]) for c in cells)
            best = max(
                (c for c in cells if len(c["seeds"]) == most),
                key=lambda c: (c.get("success_rate", 0.0), c.get("return", float("-inf"))),
            )
            choice.setdefault(task, {})[replay] = {
                "picked": best["cell"],
                "flags": best["flags"],
                "cells": cells,
            }
    return choice


def choice_markdown(choice: dict[str, dict[str, Any]]) -> str:
    """The tuning's cells, one line each, the picked one in bold."""
    lines = ["| task | replay | cell | seeds | success rate | return |", "|---|---|---|---|---|---|"]
    for task, by_replay in choice.items():
        for replay, entry in by_replay.items():
            for c in entry["cells"]:
                cell = f"**{c['cell']}**" if c["cell"] == entry["picked"] else c["cell"]
                success = "-" if "success_rate" not in c else f"{c['success_rate']:.2f}"
                ret = "-" if "return" not in c else f"{c['return']:.1f}"
                seeds = ", ".join(str(s) for s in c["seeds"])
                lines.append(f"| {task} | {replay} | {cell} | {seeds} | {success} | {ret} |")
    return (
        "\n".join(lines)
        + "\n\nEqual tuning on seeds 100 and 101: two values of each replay's own knob (uniform: the learning rate); "
        "per task and replay the cell with the highest mean success rate, then mean return, is picked (bold).\n"
    )


def aggregate_tuning(tuning_dir: Path, tasks: list[str], replays: list[str]) -> dict[str, dict[str, Any]]:
    """Write ``choice.json`` and ``choice.md`` in ``tuning_dir``; returns the choice."""
    choice = tuning_choice(tuning_dir, tasks, replays)
    if not choice:
        raise SystemExit(f"error: no finished tuning run under {tuning_dir}")
    tuning_dir.mkdir(parents=True, exist_ok=True)
    (tuning_dir / "choice.md").write_text(choice_markdown(choice))
    (tuning_dir / "choice.json").write_text(json.dumps(choice, indent=2) + "\n")
    print(f"wrote {tuning_dir / 'choice.md'}")
    return choice


def read_choice(path: Path | None) -> dict[str, dict[str, list[str]]]:
    """``{task: {replay: flags}}`` from a tuning's ``choice.json``; empty where there is none (defaults)."""
    if path is None or not Path(path).exists():
        return {}
    choice = json.loads(Path(path).read_text())
    return {task: {r: e["flags"] for r, e in by.items()} for task, by in choice.items()}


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
    """``curves.png``: per task, the median over seeds of each replay's evaluation return (bold) and every
    seed's own curve (thin), so that a split between seeds (POINT's stuck and passing runs) shows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_htse.plotting import save_figure

    fig, axes = plt.subplots(
        1, len(tasks), figsize=(4.5 * len(tasks), 3.5), squeeze=False, layout="constrained"
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, task in zip(axes[0], tasks, strict=True):
        for replay, color in zip(replays, colors, strict=False):
            runs = load(out_dir, task, replay)
            if not runs:
                continue
            for run in runs.values():
                ax.plot(*zip(*run["curve"], strict=True), color=color, alpha=0.25, linewidth=0.8)
            iterations = sorted({i for r in runs.values() for i, _ in r["curve"]})
            median = [
                statistics.median(v for r in runs.values() for i, v in r["curve"] if i == it)
                for it in iterations
            ]
            ax.plot(iterations, median, color=color, linewidth=2, label=f"{replay} ({len(runs)} seeds)")
        ax.set(title=task, xlabel="iteration")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    axes[0][0].set_ylabel("evaluation return\n(bold: median over seeds, thin: each seed)")
    path = Path(out_dir) / "curves.png"
    save_figure(fig, path)
    return path


def aggregate(out_dir: Path, tasks: list[str], replays: list[str]) -> None:
    table = rows(out_dir, tasks, replays)
    if not table:
        raise SystemExit(f"error: no finished run under {out_dir}")
    (out_dir / "table.md").write_text(markdown(table))
    curves = figure(out_dir, tasks, replays)
    print(f"wrote {out_dir / 'table.md'} and {curves}")
    if out_dir.resolve() == OUT.resolve():  # the published study: the docs page shows its figure
        DOCS_FIGURE.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(curves, DOCS_FIGURE)
        print(f"wrote {DOCS_FIGURE}")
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
    parser.add_argument(
        "--tune", action="store_true", help="run (or aggregate) the equal tuning on seeds 100-101"
    )
    parser.add_argument(
        "--tuning-dir", type=Path, default=None, help="the tuning's folder (default: <out-dir>/tuning)"
    )
    parser.add_argument(
        "--choice",
        type=Path,
        default=None,
        help="the tuning's picks (default: <tuning-dir>/choice.json if there)",
    )
    add_study_arguments(parser)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"error: --seeds must be >= 1, got {args.seeds}")
    tuning_dir = args.tuning_dir if args.tuning_dir is not None else args.out_dir / "tuning"
    if args.tune:
        if not args.table_only:
            report = run_or_exit(
                lambda: tuning_specs(tuning_dir, args.tasks, args.replays, extra), args, ROOT
            )
            exit_on_failed_runs(report, lambda: aggregate_tuning(tuning_dir, args.tasks, args.replays))
        aggregate_tuning(tuning_dir, args.tasks, args.replays)
        return
    choice_path = args.choice if args.choice is not None else tuning_dir / "choice.json"
    tuned = read_choice(choice_path)
    if args.choice is not None and not tuned:
        raise SystemExit(f"error: --choice {args.choice} does not exist or holds no pick")
    print(f"tuned flags from {choice_path}" if tuned else "no tuning choice: every replay at its defaults")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    if not args.table_only:
        report = run_or_exit(
            lambda: specs(args.out_dir, args.tasks, args.replays, seeds, extra, tuned), args, ROOT
        )
        exit_on_failed_runs(report, lambda: aggregate(args.out_dir, args.tasks, args.replays))
    aggregate(args.out_dir, args.tasks, args.replays)


if __name__ == "__main__":
    main()
