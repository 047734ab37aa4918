"""HTSE against DvD-PPO and QD-PPO on one task, with the same PPO budget (paper Fig. 3 and its table).

Every seed of every method is one run of its recipe (``recipes/htse_point.py``, ``recipes/dvd_ppo.py``,
``recipes/qd_ppo.py``, each with ``--env``: any task, ``gym:<id>`` included), run as a
:mod:`torchrl_htse.study`: one after the other, ``--jobs 2`` two at a time, or ``--ray [ADDRESS]`` each a
Ray task (``--num-cpus`` per run) on a cluster or on a local one. Whichever, each run has its own folder:

    <out-dir>/runs/<method>/seed<s>/<recipe>-<time>/   (the recipe's run directory)
    <out-dir>/runs/<method>/seed<s>/log.txt            (its stdout and stderr)

A run whose ``summary.json`` exists is not run again, and a run directory without one is resumed
(``--resume``), so an interrupted comparison continues where it stopped; a run that fails is retried from
its checkpoint (``--retries``, default 2) and then reported, and the others go on. Then it writes:

* ``median_agent_curve.png`` (Fig. 3a): per method, at each evaluation iteration, the median over seeds
  of each seed's median-agent return (``eval/median_return`` of ``eval.csv``), with a 95% percentile
  bootstrap interval of that median over seeds (resampling seeds, 2000 resamples), on the
  ``sign(r) log(1 + |r|)`` scale of :func:`torchrl_htse.metrics.signed_log`;
* ``best5_trajectories.png`` (Fig. 3b): each method's ``figures/best_trajectories.png`` of one seed
  side by side (``speeds.png`` on the intersection): the run directories do not keep the final
  positions, so the recipes' own figures are placed next to each other;
* ``table.md`` and ``compare.json``: final median-agent return, success rate, route classes found
  (all / among successful agents), QD-score, coverage, Vendi score (and the collision rate where the
  task has one), wall time and the frames each method collected, as mean and 95% bootstrap interval
  over seeds; a permutation test of HTSE against each baseline; and which route classes (the
  intersection: driving styles) the agents at the goal took, in how many seeds.

All methods get the same population budget: num_agents, envs_per_agent, steps_per_iteration and
iterations (defaults: the HTSE recipe's). HTSE's novelty-seeking data policy collects frames on top
of that (``--data-frames``); they are counted in the table's total. Evaluation rollouts (every method
evaluates every ``eval_interval`` iterations; QD-PPO also before every selection, HTSE before each of
its selections) are not training frames and are not counted.

    python benchmarks/compare.py --help
    python benchmarks/compare.py --env point --seeds 5
    python benchmarks/compare.py --env point --seeds 5 --iterations 100
    python benchmarks/compare.py --env point --seeds 5 --ray              # a local Ray cluster
    python benchmarks/compare.py --env point --seeds 5 --ray HEAD:6379    # a running one (docs/scale-out.md)
    python benchmarks/compare.py --env gym:PointMaze_UMaze-v3 --position-key achieved_goal --success-key success
    python benchmarks/compare.py --table-only --out-dir benchmarks/results/compare_point
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import markdown_cell, write_results
from _study_cli import exit_on_failed_runs, run_or_exit

from torchrl_htse.htse import HTSEConfig
from torchrl_htse.metrics import signed_log
from torchrl_htse.plotting import save_figure
from torchrl_htse.study import (
    WALL_TIME,
    RunSpec,
    StudyReport,
    add_study_arguments,
    find_run,
)
from torchrl_htse.tasks import resolve_task

ROOT = Path(__file__).resolve().parents[1]
METHODS: tuple[str, ...] = ("HTSE", "DvD-PPO", "QD-PPO")
#: the population budget every method gets, as recipe flags
SHARED = ("num_agents", "envs_per_agent", "steps_per_iteration", "iterations", "eval_interval")
#: flags only the HTSE recipe has (its data policy, embedding model and selection)
HTSE_ONLY = (
    "data_frames",
    "data_envs",
    "embedding_steps",
    "embedding_hidden",
    "num_keep",
    "selection_interval",
)
#: summary.json ``final`` metrics in the table, with their column names
TABLE_METRICS: tuple[tuple[str, str], ...] = (
    ("median_return", "median-agent return"),
    ("success_rate", "success rate"),
    ("routes", "route classes (all)"),
    ("routes_successful", "route classes (successful)"),
    ("qd_score", "QD-score"),
    ("coverage", "coverage"),
    ("vendi_score", "Vendi score"),
    ("collision_rate", "collision rate"),  # the intersection's: a column only where some run has it
)
BOOTSTRAP_SAMPLES = 2000


#: the recipe of each method; every recipe takes ``--env`` and the task's gym options
RECIPES: dict[str, str] = {"HTSE": "htse_point.py", "DvD-PPO": "dvd_ppo.py", "QD-PPO": "qd_ppo.py"}
#: the options that say which task ``--env`` is (passed to every recipe as they are)
TASK_OPTIONS = ("position_key", "success_key", "max_steps", "gym_kwargs")


def recipe_script(method: str) -> Path:
    """The recipe that runs ``method``."""
    return ROOT / "recipes" / RECIPES[method]


def htse_defaults(env: str, task_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The budget of the HTSE recipe on ``env``: its config with the task's defaults (:meth:`HTSEConfig.for_task`)."""
    cfg = HTSEConfig.for_task(env, **(task_options or {}))
    return {name: getattr(cfg, name) for name in SHARED + HTSE_ONLY}


def flags(values: dict[str, Any]) -> list[str]:
    """``{"num_agents": 4}`` -> ``["--num-agents", "4"]``."""
    out: list[str] = []
    for name, value in values.items():
        out += [f"--{name.replace('_', '-')}", str(value)]
    return out


def seed_dir(out_dir: Path, method: str, seed: int) -> Path:
    return out_dir / "runs" / method / f"seed{seed}"


def run_specs(
    env: str,
    seeds: int,
    methods: list[str],
    budgets: dict[str, dict[str, Any]],
    out_dir: Path,
    task_options: dict[str, Any] | None = None,
) -> list[RunSpec]:
    """Every (method, seed) run of the comparison, seed by seed; ``budgets[method]`` are its budget flags.

    An existing run made with another budget is refused (:meth:`torchrl_htse.study.Study.check`).
    """
    extra = ["--env", env, *flags({k: v for k, v in (task_options or {}).items() if v is not None})]
    return [
        RunSpec(
            f"{method} seed {seed}",
            recipe_script(method),
            seed_dir(out_dir, method, seed),
            args=(*extra, "--seed", str(seed), *flags(budgets[method])),
            expect=budgets[method],
        )
        for seed in range(seeds)
        for method in METHODS
        if method in methods
    ]


# -- reading runs --------------------------------------------------------------------------------------
def read_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def load_run(run: Path) -> dict[str, Any]:
    """One finished run: config, summary, median-agent curve and the frames it trained on."""
    config = json.loads((run / "config.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    evals = read_csv(run / "eval.csv")
    ppo_frames = (
        config["iterations"] * config["num_agents"] * config["envs_per_agent"] * config["steps_per_iteration"]
    )
    data_rows = read_csv(run / "data.csv")
    data_frames = int(sum(row.get("frames", 0.0) for row in data_rows)) if data_rows else 0
    wall = run.parent / WALL_TIME
    return {
        "run": run,
        "config": config,
        # the whole process (start-up, HTSE's data and embedding stages, PPO, figures) when compare.py ran it;
        # else the recipe's own wall_time_s, which starts at its population's training
        "wall_time_s": json.loads(wall.read_text())["wall_time_s"]
        if wall.exists()
        else summary["wall_time_s"],
        "process_wall_time": wall.exists(),
        "summary": summary,
        "iterations": [int(row["iteration"]) for row in evals],
        "median_return": [row["eval/median_return"] for row in evals],
        "before_recall": trained_before_recall(config, evals),
        "ppo_frames": ppo_frames,
        "data_frames": data_frames,
    }


def trained_before_recall(config: dict[str, Any], evals: list[dict[str, float]]) -> float | None:
    """The success rate of the trained population at the end, where the run's final population is the one
    after HTSE's final recall (``final_recall``); None for every other run.

    The last ``eval.csv`` row holds the trained population in ``eval/`` and the recalled one in ``post/``.

    Examples:
        >>> trained_before_recall({"final_recall": True}, [{"eval/success_rate": 0.0, "post/success_rate": 0.1}])
        0.0
        >>> trained_before_recall({}, [{"eval/success_rate": 0.2}]) is None
        True
    """
    if not config.get("final_recall") or not evals or "eval/success_rate" not in evals[-1]:
        return None
    return evals[-1]["eval/success_rate"]


def load_method(out_dir: Path, method: str) -> dict[int, dict[str, Any]]:
    """Every finished seed of ``method`` under ``out_dir``, by seed."""
    runs: dict[int, dict[str, Any]] = {}
    for folder in sorted((out_dir / "runs" / method).glob("seed*")):
        run = find_run(folder)
        if run is not None and (run / "summary.json").exists():
            runs[int(folder.name.removeprefix("seed"))] = load_run(run)
    return runs


# -- statistics ----------------------------------------------------------------------------------------
def bootstrap_median_interval(
    values: np.ndarray, *, samples: int = BOOTSTRAP_SAMPLES, level: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median over seeds (axis 0) and its percentile-bootstrap interval (resampling seeds).

    Args:
        values: ``[seeds, points]``.

    Keyword Args:
        samples: bootstrap resamples.
        level: coverage of the interval.
        seed: seed of the resampling.

    Returns:
        ``(median, low, high)``, each ``[points]``.
    """
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(values), size=(samples, len(values)))
    medians = np.median(values[picks], axis=1)  # [samples, points]
    alpha = (1 - level) / 2
    return (
        np.median(values, axis=0),
        np.quantile(medians, alpha, axis=0),
        np.quantile(medians, 1 - alpha, axis=0),
    )


def bootstrap_mean_interval(
    values: list[float], *, samples: int = BOOTSTRAP_SAMPLES, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """A percentile-bootstrap interval of the mean over seeds (resampling seeds).

    Examples:
        >>> low, high = bootstrap_mean_interval([0.5, 0.6, 0.7, 0.4, 0.6])
        >>> 0.4 <= low < 0.56 < high <= 0.7
        True
    """
    x = np.asarray(values, dtype=np.float64)
    means = x[np.random.default_rng(seed).integers(0, len(x), size=(samples, len(x)))].mean(axis=1)
    alpha = (1 - level) / 2
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1 - alpha))


def permutation_test(a: list[float], b: list[float], *, samples: int = 20000, seed: int = 0) -> float:
    """Two-sided p-value of a difference in means between two methods' seeds (labels exchanged).

    Every split of the pooled runs into groups of ``len(a)`` and ``len(b)`` when there are at most
    ``samples`` of them (252 for 5 seeds each, so p can go down to 2 / 252), else ``samples`` random ones.
    The runs of two methods share seeds but nothing else, so they are treated as independent samples.

    Examples:
        >>> permutation_test([1.0, 1.1, 0.9, 1.2, 1.0], [0.0, 0.1, -0.1, 0.2, 0.0]) < 0.05
        True
        >>> permutation_test([1.0, 0.0, 1.0], [0.0, 1.0, 1.0])
        1.0
    """
    pooled = np.asarray([*a, *b], dtype=np.float64)
    n, k = len(pooled), len(a)
    observed = abs(np.mean(a) - np.mean(b))
    if math.comb(n, k) <= samples:
        splits = np.array([list(c) for c in itertools.combinations(range(n), k)])
    else:
        rng = np.random.default_rng(seed)
        splits = np.argsort(rng.random((samples, n)), axis=1)[:, :k]
    mask = np.zeros((len(splits), n), dtype=bool)
    np.put_along_axis(mask, splits, True, axis=1)
    first = (pooled * mask).sum(1) / k
    second = (pooled * ~mask).sum(1) / (n - k)
    return float(np.mean(np.abs(first - second) >= observed - 1e-12))


#: the metrics on which HTSE is tested against each baseline
TESTED: tuple[str, ...] = ("success_rate", "routes_successful", "qd_score")


def significance_rows(
    results: dict[str, dict[int, dict[str, Any]]], level: float = 0.05
) -> list[dict[str, Any]]:
    """HTSE against each baseline on :data:`TESTED`: means, difference and :func:`permutation_test`'s p-value."""
    rows = []
    htse = results.get(METHODS[0], {})
    for baseline in METHODS[1:]:
        other = results.get(baseline, {})
        for metric in TESTED:
            a = [r["summary"]["final"][metric] for r in htse.values() if metric in r["summary"]["final"]]
            b = [r["summary"]["final"][metric] for r in other.values() if metric in r["summary"]["final"]]
            if len(a) < 2 or len(b) < 2:
                continue
            p = permutation_test(a, b)
            rows.append(
                {
                    "metric": metric,
                    "baseline": baseline,
                    "htse": float(np.mean(a)),
                    "other": float(np.mean(b)),
                    "difference": float(np.mean(a) - np.mean(b)),
                    "p_value": p,
                    "significant": p < level,
                    "seeds": [len(a), len(b)],
                }
            )
    return rows


def successful_routes(summary: dict[str, Any]) -> list[str] | None:
    """The route classes (styles on the intersection) of a run's agents at the goal at the end, or None.

    None where the task has no routes or no success test, or the summary predates ``reached_goal``.

    Examples:
        >>> successful_routes({"routes": ["above", "below", "above"], "reached_goal": [True, False, True]})
        ['above']
    """
    routes, reached = summary.get("routes"), summary.get("reached_goal")
    if routes is None or reached is None:
        return None
    return sorted({route for route, ok in zip(routes, reached, strict=True) if ok})


def route_seed_counts(runs: dict[int, dict[str, Any]], *, together: bool = False) -> dict[str, int] | None:
    """How many seeds have each route class among their successful agents (None where unknown).

    With ``together``, how many seeds have each *set* of route classes at the goal, named ``"a + b"``
    (``"none"``: no agent at the goal): whether two styles come out of the same run.

    Examples:
        >>> def run(routes, reached):
        ...     return {"summary": {"routes": routes, "reached_goal": reached}}
        >>> runs = {0: run(["rush", "wait"], [True, True]), 1: run(["rush", "wait"], [True, False])}
        >>> route_seed_counts(runs), route_seed_counts(runs, together=True)
        ({'rush': 2, 'wait': 1}, {'rush': 1, 'rush + wait': 1})
    """
    per_seed = [successful_routes(r["summary"]) for r in runs.values()]
    if any(routes is None for routes in per_seed):
        return None
    counts: dict[str, int] = {}
    for routes in per_seed:
        for route in [" + ".join(routes) or "none"] if together else routes:
            counts[route] = counts.get(route, 0) + 1
    return dict(sorted(counts.items(), key=lambda item: (-item[1], item[0])))


def routes_table(rows: list[dict[str, Any]]) -> str:
    """Per method, the route classes among successful agents and in how many seeds each appears."""
    lines = [
        "| method | seeds with an agent at the goal | route classes among successful agents (seeds) "
        "| route classes together in one run (seeds) |"
    ]
    lines.append("|---|---|---|---|")
    for row in rows:
        counts, reached = row.get("successful_routes"), row.get("seeds_with_success")
        if counts is None:
            continue
        seeds = len(row["seeds"])
        shown = ", ".join(f"{route} ({n}/{seeds})" for route, n in counts.items()) or "none"
        together = ", ".join(f"{routes} ({n}/{seeds})" for routes, n in row["successful_route_sets"].items())
        lines.append(
            f"| {row['method']} | {reached}/{seeds} | {markdown_cell(shown)} | {markdown_cell(together)} |"
        )
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value)."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


# -- outputs -------------------------------------------------------------------------------------------
def plot_median_agent_curve(results: dict[str, dict[int, dict[str, Any]]], path: Path) -> Path:
    """Fig. 3a: median over seeds of the median agent's return, with its bootstrap 95% interval."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for method, runs in results.items():
        if not runs:
            continue
        common = sorted(set.intersection(*(set(r["iterations"]) for r in runs.values())))
        values = np.array(
            [[dict(zip(r["iterations"], r["median_return"]))[i] for i in common] for r in runs.values()]
        )
        scaled = signed_log(torch.as_tensor(values, dtype=torch.float64)).numpy()
        median, low, high = bootstrap_median_interval(scaled)
        (line,) = ax.plot(common, median, label=f"{method} ({len(runs)} seeds)")
        ax.fill_between(common, low, high, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("iteration")
    ax.set_ylabel("median-agent return, sign(r) log(1 + |r|)")
    ax.set_title("median agent across seeds (95% bootstrap interval)")
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_best5_side_by_side(
    results: dict[str, dict[int, dict[str, Any]]], seed: int, path: Path
) -> Path | None:
    """Fig. 3b: each method's best-5 trajectory figure of run ``seed`` next to each other."""
    panels = []
    for method, runs in results.items():
        run = runs.get(seed)
        if run is None:
            continue
        for name in ("best_trajectories.png", "speeds.png"):  # POINT/MAZE, intersection
            image = run["run"] / "figures" / name
            if image.exists():
                panels.append((method, image))
                break
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 5), squeeze=False)
    for ax, (method, image) in zip(axes[0], panels, strict=True):
        ax.imshow(plt.imread(image))
        ax.set_title(f"{method}, seed {seed}")
        ax.axis("off")
    return save_figure(fig, path)


def table_rows(results: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per method: mean and std over seeds of every table metric, wall time and frames."""
    rows = []
    for method, runs in results.items():
        if not runs:
            continue
        row: dict[str, Any] = {"method": method, "seeds": sorted(runs)}
        for key, _ in TABLE_METRICS:
            values = [r["summary"]["final"][key] for r in runs.values() if key in r["summary"]["final"]]
            if values:
                low, high = bootstrap_mean_interval(values)
                row[key] = {**dict(zip(("mean", "std"), mean_std(values))), "low": low, "high": high}
            else:
                row[key] = None
        row["successful_routes"] = route_seed_counts(runs)
        row["successful_route_sets"] = route_seed_counts(runs, together=True)
        row["seeds_with_success"] = sum(
            bool(r["summary"].get("reached_goal") and any(r["summary"]["reached_goal"]))
            for r in runs.values()
        )
        before = [r["before_recall"] for r in runs.values() if r.get("before_recall") is not None]
        row["before_recall"] = (
            None
            if not before
            else {
                "runs": len(before),
                "success_rate": dict(zip(("mean", "std"), mean_std(before))),
                "seeds_with_success": sum(v > 0 for v in before),
            }
        )
        row["wall_time_s"] = dict(zip(("mean", "std"), mean_std([r["wall_time_s"] for r in runs.values()])))
        ppo = [r["ppo_frames"] for r in runs.values()]
        data = [r["data_frames"] for r in runs.values()]
        row["ppo_frames"] = dict(zip(("mean", "std"), mean_std(ppo)))
        row["data_frames"] = dict(zip(("mean", "std"), mean_std(data)))
        row["total_frames"] = dict(zip(("mean", "std"), mean_std([p + d for p, d in zip(ppo, data)])))
        row["budget"] = {k: runs[min(runs)]["config"].get(k) for k in SHARED}
        row["process_wall_time"] = all(r["process_wall_time"] for r in runs.values())
        rows.append(row)
    return rows


def _fmt(cell: dict[str, float] | None, digits: int) -> str:
    """``mean [low, high]`` (the bootstrap interval) where there is one, else ``mean ± std``."""
    if cell is None or any(math.isnan(v) for v in cell.values()):
        return "n/a"
    if "low" in cell:
        return f"{cell['mean']:.{digits}f} [{cell['low']:.{digits}f}, {cell['high']:.{digits}f}]"
    return f"{cell['mean']:.{digits}f} ± {cell['std']:.{digits}f}"


def significance_table(tests: list[dict[str, Any]]) -> str:
    """HTSE against each baseline, one line per (metric, baseline), with what is significant at 5%."""
    if not tests:
        return ""
    lines = [
        "| metric | HTSE | baseline | difference | p (permutation) | significant at 5% |",
        "|---|---|---|---|---|---|",
    ]
    for t in tests:
        lines.append(
            f"| {t['metric']} | {t['htse']:.3g} | {t['baseline']} {t['other']:.3g} | {t['difference']:+.3g} "
            f"| {t['p_value']:.3f} | {'yes' if t['significant'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def _frames(row: dict[str, Any]) -> str:
    total, data = row["total_frames"]["mean"], row["data_frames"]["mean"]
    text = f"{total:,.0f}"
    if data:
        text += f" ({row['ppo_frames']['mean']:,.0f} PPO + {data:,.0f} data policy)"
    return text


def markdown_table(rows: list[dict[str, Any]], env: str, jobs: int = 1, nodes: int = 1) -> str:
    """The table as markdown, with a line on what it was measured on."""
    header = [
        "method",
        "seeds",
        "median-agent return",
        "success rate",
        "route classes (all / successful)",
        "QD-score",
        "coverage",
        "Vendi score",
        "wall time (s)",
        "frames",
    ]
    collisions = any(row.get("collision_rate") is not None for row in rows)
    if collisions:
        header.insert(-2, "collision rate")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [
            row["method"],
            str(len(row["seeds"])),
            _fmt(row["median_return"], 1),
            _fmt(row["success_rate"], 2),
            f"{_fmt(row['routes'], 1)} / {_fmt(row['routes_successful'], 1)}",
            _fmt(row["qd_score"], 0),
            _fmt(row["coverage"], 3),
            _fmt(row["vendi_score"], 2),
            _fmt(row["wall_time_s"], 0),
            _frames(row),
        ]
        if collisions:
            cells.insert(-2, _fmt(row.get("collision_rate"), 2))
        lines.append("| " + " | ".join(cells) + " |")
    budget = rows[0]["budget"] if rows else {}
    for row in rows:
        if row.get("before_recall"):
            b = row["before_recall"]
            lines += [
                "",
                f"{row['method']}'s final population is the one after its final recall (`--final-recall`: the agents "
                f"of the last selection compete once more, nothing is mutated); before it, the trained population "
                f"had {b['success_rate']['mean']:.2f} of its agents at the goal on average, and an agent at the goal "
                f"in {b['seeds_with_success']} of {b['runs']} runs.",
            ]
    lines += [
        "",
        f"{env.upper()}, final evaluation of each run, mean over seeds [95% percentile-bootstrap interval of "
        "the mean, resampling seeds]; budget per method: "
        + ", ".join(f"{k} = {v}" for k, v in budget.items())
        + ". Frames are training frames (PPO, plus HTSE's novelty-seeking data policy); evaluation "
        "rollouts are not counted. Wall time: "
        + (
            "the recipe's whole process (HTSE's includes its data-policy and embedding stages), "
            if all(row["process_wall_time"] for row in rows)
            else "partly from the runs' summary.json, which counts from the start of PPO training only, "
        )
        + (
            "one run at a time."
            if jobs == 1
            else f"up to {jobs} runs at a time "
            + ("on the same cores." if nodes == 1 else f"on {nodes} nodes of a Ray cluster.")
        ),
    ]
    return "\n".join(lines) + "\n"


def aggregate(
    out_dir: Path, env: str, figure_seed: int | None, argv: list[str] | None = None
) -> list[dict[str, Any]]:
    """Read every finished run under ``out_dir`` and write the figures, ``table.md`` and ``compare.json``.

    Raises:
        RuntimeError: if no method has a finished run, or the methods' population budgets differ.
    """
    results = {method: load_method(out_dir, method) for method in METHODS}
    if not any(results.values()):
        raise RuntimeError(f"no finished run under {out_dir / 'runs'}")
    budgets = {
        m: {k: r["config"].get(k) for k in SHARED} for m, runs in results.items() for r in runs.values()
    }
    if len({json.dumps(b, sort_keys=True) for b in budgets.values()}) > 1:
        raise RuntimeError(f"the runs under {out_dir} have different population budgets: {budgets}")
    plot_median_agent_curve(results, out_dir / "median_agent_curve.png")
    seeds = set.intersection(*(set(runs) for runs in results.values() if runs))
    seed = figure_seed if figure_seed is not None else (min(seeds) if seeds else None)
    if seed is not None:
        plot_best5_side_by_side(results, seed, out_dir / "best5_trajectories.png")
    rows = table_rows(results)
    jobs_file = out_dir / "jobs.json"
    record = json.loads(jobs_file.read_text()) if jobs_file.exists() else {}
    tests = significance_rows(results)
    (out_dir / "table.md").write_text(
        markdown_table(rows, env, record.get("jobs", 1), record.get("nodes", 1))
        + (
            "\nHTSE against each baseline: two-sided permutation test of the difference in means over seeds "
            "(every split of the pooled runs).\n\n" + significance_table(tests)
            if tests
            else ""
        )
        + (
            "\nAt the end of each run: the route classes of the agents at the goal, and how many seeds have "
            "each.\n\n" + routes_table(rows)
            if routes_table(rows)
            else ""
        )
    )
    print(f"wrote {out_dir / 'table.md'}")
    json_rows = [
        {
            **row,
            "runs": [str(results[row["method"]][s]["run"].relative_to(out_dir)) for s in row["seeds"]],
            "configs": {s: results[row["method"]][s]["config"] for s in row["seeds"]},
            "commits": {s: results[row["method"]][s]["summary"].get("commit") for s in row["seeds"]},
        }
        for row in rows
    ]
    # the code that made the runs, as their summary.json says (several where a comparison spans commits);
    # runs from before summaries recorded it fall back to the checkout's commit now
    commits = sorted(
        {str(r["summary"].get("commit", "unknown")) for runs in results.values() for r in runs.values()}
    )
    # the runs' command lines (a --table-only refresh keeps them, and says its own apart)
    run_commands = record.get("commands") or [command_line(argv)]
    write_results(
        out_dir / "compare.json",
        "compare",
        json_rows,
        commit=None if commits == ["unknown"] else ", ".join(commits),
        env=env,
        command=run_commands[-1],
        commands=run_commands,
        table_command=command_line(argv),
        interval="table: mean over seeds, 95% percentile bootstrap of the mean; curve: median over seeds",
        tests=tests,
        figure_seed=seed,
    )
    return rows


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Run HTSE, DvD-PPO and QD-PPO with the same budget over several seeds and compare them.",
    )
    parser.add_argument("--env", default="point", help="task: a registered one or gym:<id> (default: point)")
    parser.add_argument("--position-key", default=None, help="gym:<id> only: see the recipes' --position-key")
    parser.add_argument("--success-key", default=None, help="gym:<id> only: see the recipes' --success-key")
    parser.add_argument("--max-steps", type=int, default=None, help="gym:<id> only: episode length")
    parser.add_argument("--gym-kwargs", default=None, help="gym:<id> only: a JSON object for gymnasium.make")
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0 .. seeds-1 per method (default: 5)")
    parser.add_argument(
        "--out-dir", type=Path, default=None, help="output folder (default: benchmarks/results/compare_<env>)"
    )
    parser.add_argument("--table-only", action="store_true", help="only aggregate the finished runs")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(METHODS),
        choices=list(METHODS),
        help="methods to run (default: all); the table always shows every method with finished runs",
    )
    parser.add_argument(
        "--figure-seed", type=int, default=None, help="seed of the best-5 figure (default: the first)"
    )
    budget = parser.add_argument_group("budget (default: the HTSE recipe's)")
    for name in SHARED:
        budget.add_argument(f"--{name.replace('_', '-')}", type=int, default=None, help="every method")
    for name in HTSE_ONLY:
        budget.add_argument(f"--{name.replace('_', '-')}", type=int, default=None, help="HTSE only")
    budget.add_argument(
        "--checkpoint-interval", type=int, default=None, help="every method (default: the recipes')"
    )
    add_study_arguments(parser)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    task_options = {k: getattr(args, k) for k in TASK_OPTIONS if getattr(args, k) is not None}
    try:
        task = resolve_task(args.env, **task_options)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    out_dir = args.out_dir or ROOT / "benchmarks" / "results" / f"compare_{task.slug}"
    if not args.table_only:
        defaults = htse_defaults(args.env, task_options)
        chosen = {k: (getattr(args, k) if getattr(args, k) is not None else defaults[k]) for k in defaults}
        shared = {k: chosen[k] for k in SHARED}
        if args.checkpoint_interval is not None:
            shared["checkpoint_interval"] = args.checkpoint_interval
        htse = {**shared, **{k: chosen[k] for k in HTSE_ONLY}}
        budgets = {method: htse if method == "HTSE" else shared for method in METHODS}
        report = run_or_exit(
            lambda: run_specs(args.env, args.seeds, args.methods, budgets, out_dir, task_options), args, ROOT
        )
        record_jobs(out_dir, report, command_line(argv))
        exit_on_failed_runs(report, lambda: aggregate(out_dir, args.env, args.figure_seed, argv))
    aggregate(out_dir, args.env, args.figure_seed, argv)


def record_jobs(out_dir: Path, report: StudyReport, command: str) -> None:
    """Remember the most runs that ran at once and on how many nodes (their wall times depend on it), and
    every command line that ran them (a comparison resumed with other flags has several)."""
    path = out_dir / "jobs.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    out_dir.mkdir(parents=True, exist_ok=True)
    commands = previous.get("commands", [])
    record = {
        "jobs": max(previous.get("jobs", 1), report.most_at_once),
        "nodes": max(previous.get("nodes", 1), report.backend["nodes"]),
        "commands": commands + ([command] if command not in commands else []),
    }
    path.write_text(json.dumps(record) + "\n")


def command_line(argv: list[str] | None) -> str:
    """How this comparison was called, as a command to run from the repository root."""
    return " ".join(["python benchmarks/compare.py", *(argv or [])])


if __name__ == "__main__":
    main()
