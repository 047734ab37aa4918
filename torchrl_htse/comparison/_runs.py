"""What a comparison runs (its methods and their budget) and reading its finished runs back.

A comparison's runs lie one folder per method and seed (``benchmarks/compare.py`` makes them as a
:mod:`torchrl_htse.study`):

    <out_dir>/runs/<method>/seed<s>/<recipe>-<time>/   (the recipe's run directory)
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl_htse.experiment import TIMELINE, read_timeline
from torchrl_htse.study import WALL_TIME, RunSpec, find_run

if TYPE_CHECKING:
    from torchrl_htse.tasks import Task

#: the methods of a comparison, HTSE first: it is tested against each of the others. ``HTSE-paper`` is the
#: HTSE recipe with the paper's method as written (:data:`METHOD_SETTINGS`), to show what the mechanisms
#: added since (elitist selection, the final recall, the hold) bring; ``MAP-Elites`` is the QD field's
#: baseline (:data:`ARCHIVE_METHODS`)
METHODS: tuple[str, ...] = ("HTSE", "HTSE-paper", "DvD-PPO", "QD-PPO", "MAP-Elites")
#: the methods that run the HTSE recipe (with its data policy's and embedding model's budget, :data:`HTSE_FIELDS`)
HTSE_METHODS: tuple[str, ...] = ("HTSE", "HTSE-paper")
#: the methods that train no population: their result is the archive of every policy they evaluated
#: (``summary.json``'s ``run_archive``, ``archive.csv``), which the comparison's archive table sets beside the
#: population methods' archive of every agent they evaluated; they need a task with a descriptor box
ARCHIVE_METHODS: tuple[str, ...] = ("MAP-Elites",)
#: config fields a method sets over its recipe's and task's defaults (passed as flags, checked on resume):
#: HTSE-paper selects among the current agents only, recalls nothing, holds nothing, mutates every agent it does
#: not choose and selects every M iterations up to the end (paper Sec. III-B)
METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "HTSE-paper": {
        "elitist": False,
        "final_recall": False,
        "hold_coef": 0.0,
        "keep_successful": False,
        "final_iterations": 0,
    },
}
#: the population budget every method gets, as recipe config fields
SHARED_FIELDS: tuple[str, ...] = (
    "num_agents",
    "envs_per_agent",
    "steps_per_iteration",
    "iterations",
    "eval_interval",
)
#: fields only the HTSE recipe has (its data policy, embedding model and selection)
HTSE_FIELDS: tuple[str, ...] = (
    "data_frames",
    "data_envs",
    "embedding_steps",
    "embedding_hidden",
    "num_keep",
    "selection_interval",
)
#: the recipe of each method, a script in the repository's ``recipes/``; each takes ``--env`` and the task's
#: gym options
RECIPES: dict[str, str] = {
    "HTSE": "htse_point.py",
    "HTSE-paper": "htse_point.py",
    "DvD-PPO": "dvd_ppo.py",
    "QD-PPO": "qd_ppo.py",
    "MAP-Elites": "map_elites.py",
}
#: the options that say which task ``--env`` is (passed to every recipe as they are)
TASK_OPTIONS: tuple[str, ...] = ("position_key", "success_key", "max_steps", "gym_kwargs")

#: one finished run, as :func:`load_run` reads it
Run = dict[str, Any]
#: every finished run of a comparison: ``{method: {seed: run}}``
Results = dict[str, dict[int, Run]]


def default_methods(task: Task) -> list[str]:
    """The methods a comparison runs on ``task`` unless told: all of :data:`METHODS`, the
    :data:`ARCHIVE_METHODS` only where the task has a descriptor box for their archive (:attr:`Task.arena`).

    Examples:
        >>> from torchrl_htse.tasks import resolve_task
        >>> default_methods(resolve_task("ant_omni"))[-1], "MAP-Elites" in default_methods(resolve_task("intersection"))
        ('MAP-Elites', False)
    """
    return [m for m in METHODS if m not in ARCHIVE_METHODS or task.arena is not None]


def htse_budget(env: str, task_options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The budget of the HTSE recipe on ``env``: its config with the task's defaults (``HTSEConfig.for_task``).

    Returns:
        Every field of :data:`SHARED_FIELDS` and :data:`HTSE_FIELDS` with its value.

    Raises:
        ValueError: if ``env`` names no task (or ``task_options`` do not fit it).

    Examples:
        >>> budget = htse_budget("maze")
        >>> budget["steps_per_iteration"], budget["iterations"]
        (100, 1200)
    """
    from torchrl_htse.htse import (
        HTSEConfig,
    )  # the method's defaults: the rest of this package needs none of it

    cfg = HTSEConfig.for_task(env, **(task_options or {}))
    return {name: getattr(cfg, name) for name in SHARED_FIELDS + HTSE_FIELDS}


def budget_flags(values: Mapping[str, Any]) -> list[str]:
    """Config fields as recipe flags (a bool as ``--name`` or ``--no-name``).

    Examples:
        >>> budget_flags({"num_agents": 4, "gae_lambda": 0.95, "elitist": False})
        ['--num-agents', '4', '--gae-lambda', '0.95', '--no-elitist']
    """
    out: list[str] = []
    for name, value in values.items():
        flag = name.replace("_", "-")
        if isinstance(value, bool):
            out.append(f"--{flag}" if value else f"--no-{flag}")
        else:
            out += [f"--{flag}", str(value)]
    return out


def seed_dir(out_dir: Path, method: str, seed: int) -> Path:
    """The folder of one (method, seed) run of the comparison in ``out_dir``.

    Examples:
        >>> seed_dir(Path("compare_point"), "QD-PPO", 4).as_posix()
        'compare_point/runs/QD-PPO/seed4'
    """
    return Path(out_dir) / "runs" / method / f"seed{seed}"


def comparison_specs(
    env: str,
    seeds: int,
    methods: Iterable[str],
    budgets: Mapping[str, Mapping[str, Any]],
    out_dir: Path,
    *,
    recipes: Path,
    task_options: Mapping[str, Any] | None = None,
) -> list[RunSpec]:
    """Every (method, seed) run of the comparison, seed by seed, as a :class:`~torchrl_htse.study.Study` runs it.

    Args:
        env: the task of every run.
        seeds: seeds ``0 .. seeds - 1`` of every method.
        methods: the methods to run, of :data:`METHODS` (in that order whatever the order given).
        budgets: each method's budget, config fields (:data:`SHARED_FIELDS`, and :data:`HTSE_FIELDS` for
            :data:`HTSE_METHODS`): its flags, and what an existing run's config must hold (one made with another
            budget is refused by :meth:`~torchrl_htse.study.Study.check`); :data:`METHOD_SETTINGS` are added
            to both.
        out_dir: the comparison's folder.

    Keyword Args:
        recipes: the folder of the recipes (:data:`RECIPES`).
        task_options: :data:`TASK_OPTIONS` given, passed to every recipe.

    Raises:
        ValueError: naming ``methods`` or ``budgets``, for a method that is not one of :data:`METHODS` or
            has no budget, or ``seeds`` below 1.

    Examples:
        >>> budget = {"iterations": 2}
        >>> specs = comparison_specs("point", 2, ["QD-PPO", "HTSE"], {"HTSE": budget, "QD-PPO": budget},
        ...                          Path("compare_point"), recipes=Path("recipes"))
        >>> [spec.name for spec in specs]
        ['HTSE seed 0', 'QD-PPO seed 0', 'HTSE seed 1', 'QD-PPO seed 1']
        >>> specs[1].script.as_posix(), specs[1].args
        ('recipes/qd_ppo.py', ('--env', 'point', '--seed', '0', '--iterations', '2'))
    """
    methods = list(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods: {unknown} are not methods of a comparison ({list(METHODS)})")
    missing = [m for m in methods if m not in budgets]
    if missing:
        raise ValueError(f"budgets: no budget for {missing}")
    runs = {
        method: (Path(recipes) / RECIPES[method], {**budgets[method], **METHOD_SETTINGS.get(method, {})})
        for method in METHODS
        if method in methods
    }
    return recipe_specs(env, seeds, runs, out_dir, task_options=task_options)


def recipe_specs(
    env: str,
    seeds: int,
    runs: Mapping[str, tuple[Path, Mapping[str, Any]]],
    out_dir: Path,
    *,
    task_options: Mapping[str, Any] | None = None,
) -> list[RunSpec]:
    """Seeds ``0 .. seeds - 1`` of each named run ``{name: (recipe script, config fields)}``, seed by seed, in
    ``out_dir/runs/<name>/seed<s>``: the fields are the recipe's flags and what a resumed run's config must
    hold (:meth:`~torchrl_htse.study.Study.check`). A comparison's methods and an ablation study's variants.

    Raises:
        ValueError: naming ``seeds`` if it is below 1.

    Examples:
        >>> specs = recipe_specs("maze", 1, {"random-K": (Path("recipes/htse_point.py"), {"selection": "random"})},
        ...                      Path("ablations_maze"))
        >>> specs[0].name, specs[0].args
        ('random-K seed 0', ('--env', 'maze', '--seed', '0', '--selection', 'random'))
    """
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    extra = ["--env", env, *budget_flags({k: v for k, v in (task_options or {}).items() if v is not None})]
    return [
        RunSpec(
            f"{name} seed {seed}",
            Path(script),
            seed_dir(out_dir, name, seed),
            args=(*extra, "--seed", str(seed), *budget_flags(fields)),
            expect=dict(fields),
        )
        for seed in range(seeds)
        for name, (script, fields) in runs.items()
    ]


def _read_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


#: the share of a run's last iterations whose evaluations :func:`trained_population` counts
LAST_SHARE = 0.2


def trained_population(
    config: Mapping[str, Any],
    summary: Mapping[str, Any],
    evals: Sequence[Mapping[str, float]],
    timeline: Sequence[Mapping[str, Any]] | None,
) -> dict[str, Any]:
    """What the trained population holds at the end of a run, whatever came after its training (a final recall).

    Args:
        config: the run's ``config.json``.
        summary: its ``summary.json``.
        evals: its ``eval.csv`` rows.
        timeline: its ``timeline.csv`` rows (:func:`~torchrl_htse.experiment.read_timeline`), None without one.

    Returns:
        ``final``: the metrics of the last ``eval.csv`` row's ``eval/`` columns (over the summary's ``final``
        for a run without a recall, whose final population is the trained one); ``routes`` and ``reached_goal``: per agent at the last
        evaluation (from the timeline; the summary's where the run recalled nothing; None where unknown);
        ``last_evaluations_with_success``: the share of the evaluations in the last :data:`LAST_SHARE` of
        the iterations with an agent at the goal (None without success); ``retention``: successful route
        classes at the end over those ever seen at an evaluation (the summary's).

    Examples:
        >>> evals = [{"iteration": i, "eval/success_rate": s, "post/success_rate": 0.5}
        ...          for i, s in [(80, 0.0), (90, 0.1), (100, 0.0)]]
        >>> timeline = [{"iteration": 100, "phase": "eval", "success": ok, "route": r}
        ...             for ok, r in [(False, "a"), (False, "b")]]
        >>> out = trained_population({"iterations": 100, "final_recall": True}, {"final": {}}, evals, timeline)
        >>> out["final"], out["reached_goal"], out["last_evaluations_with_success"]
        ({'success_rate': 0.0}, [False, False], 0.5)
    """
    last = evals[-1] if evals else {}
    trained = {k.removeprefix("eval/"): v for k, v in last.items() if k.startswith("eval/")}
    recalled = bool(config.get("final_recall"))
    # without a recall the summary's final population is the trained one (the eval row may hold fewer metrics)
    final = trained if recalled else {**summary["final"], **trained}
    routes = reached = None
    if timeline:
        at_end = [r for r in timeline if r["phase"] == "eval"]
        if at_end:
            end = max(r["iteration"] for r in at_end)
            rows = [r for r in at_end if r["iteration"] == end]
            if all(r["success"] is not None and r["route"] is not None for r in rows):
                routes, reached = [r["route"] for r in rows], [bool(r["success"]) for r in rows]
    elif not recalled:
        routes, reached = summary.get("routes"), summary.get("reached_goal")
    cutoff = (1 - LAST_SHARE) * config.get("iterations", 0)
    tail = [r["eval/success_rate"] for r in evals if r["iteration"] > cutoff and "eval/success_rate" in r]
    return {
        "final": final,
        "routes": routes,
        "reached_goal": reached,
        "last_evaluations_with_success": sum(v > 0 for v in tail) / len(tail) if tail else None,
        "retention": summary.get("retention"),
    }


def load_run(run: Path, *, population: bool = True) -> Run:
    """One finished run: config, summary, median-agent curve and the frames it trained on.

    Args:
        run: a recipe's run directory, with ``config.json`` and ``summary.json``.

    Keyword Args:
        population: whether the run trained a population (False for :data:`ARCHIVE_METHODS`: its ``trained``
            is None, its frames are the ``frames`` its summary counts).

    Returns:
        ``{"run", "config", "summary", "trained", "wall_time_s", "process_wall_time", "iterations",
        "median_return", "ppo_frames", "data_frames", "frames"}`` (``trained``: :func:`trained_population`,
        what the tables report; ``frames``: every training frame, PPO's and the data policy's, or an archive
        method's evaluations): the wall time is the whole process's (the study's ``wall_time.json`` beside
        the run directory, ``process_wall_time`` True) where there is one, else the recipe's own, which starts
        at its population's training.

    Raises:
        ValueError: if ``run`` has no ``summary.json`` (it has not finished).
    """
    run = Path(run)
    if not (run / "summary.json").exists():
        raise ValueError(f"run: {run} has no summary.json (not a finished run)")
    config = json.loads((run / "config.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    evals = _read_csv(run / "eval.csv")
    timeline = read_timeline(run / TIMELINE) if (run / TIMELINE).exists() else None
    if population:
        ppo_frames = (
            config["iterations"]
            * config["num_agents"]
            * config["envs_per_agent"]
            * config["steps_per_iteration"]
        )
        data_rows = _read_csv(run / "data.csv")
        data_frames = int(sum(row.get("frames", 0.0) for row in data_rows)) if data_rows else 0
        frames = ppo_frames + data_frames
    else:
        ppo_frames = data_frames = 0
        frames = int(summary["frames"])
    wall = run.parent / WALL_TIME
    return {
        "run": run,
        "config": config,
        # the whole process (start-up, HTSE's data and embedding stages, PPO, figures) when a study ran it;
        # else the recipe's own wall_time_s, which starts at its population's training
        "wall_time_s": json.loads(wall.read_text())["wall_time_s"]
        if wall.exists()
        else summary["wall_time_s"],
        "process_wall_time": wall.exists(),
        "summary": summary,
        "trained": trained_population(config, summary, evals, timeline) if population else None,
        "iterations": [int(row["iteration"]) for row in evals],
        "median_return": [row["eval/median_return"] for row in evals],
        "ppo_frames": ppo_frames,
        "data_frames": data_frames,
        "frames": frames,
    }


def load_method(out_dir: Path, method: str) -> dict[int, Run]:
    """Every finished seed of ``method`` under ``out_dir`` (:func:`load_run`), by seed; empty without any."""
    runs: dict[int, Run] = {}
    for folder in sorted((Path(out_dir) / "runs" / method).glob("seed*")):
        run = find_run(folder)
        if run is not None and (run / "summary.json").exists():
            runs[int(folder.name.removeprefix("seed"))] = load_run(
                run, population=method not in ARCHIVE_METHODS
            )
    return runs


def load_comparison(out_dir: Path, methods: Iterable[str] = METHODS) -> Results:
    """Every finished run of every method under ``out_dir``: ``{method: {seed: run}}``, each method present
    (empty without finished runs).

    Raises:
        RuntimeError: if no method has a finished run, or the methods' population budgets
            (:data:`SHARED_FIELDS`) differ.

    Examples:
        >>> import tempfile
        >>> load_comparison(Path(tempfile.mkdtemp()))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        RuntimeError: no finished run under .../runs
    """
    results = {method: load_method(out_dir, method) for method in methods}
    if not any(results.values()):
        raise RuntimeError(f"no finished run under {Path(out_dir) / 'runs'}")
    budgets = {
        m: {k: r["config"].get(k) for k in SHARED_FIELDS}
        for m, runs in results.items()
        for r in runs.values()
    }
    if len({json.dumps(b, sort_keys=True) for b in budgets.values()}) > 1:
        raise RuntimeError(f"the runs under {out_dir} have different population budgets: {budgets}")
    return results


def run_commits(results: Results) -> list[str]:
    """The commits that made the runs, as their ``summary.json`` say, sorted (``"unknown"`` for runs from
    before summaries recorded it).

    Examples:
        >>> run = lambda commit: {"summary": {"commit": commit}}
        >>> run_commits({"HTSE": {0: run("b2"), 1: run("a1")}, "QD-PPO": {0: {"summary": {}}}})
        ['a1', 'b2', 'unknown']
    """
    return sorted(
        {str(r["summary"].get("commit", "unknown")) for runs in results.values() for r in runs.values()}
    )
