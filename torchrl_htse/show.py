"""Look at what a run found: figures, a table of the agents and a video, for any run directory or zoo.

    python -m torchrl_htse.show runs/htse_point-<time>                 # figures and the agent table
    python -m torchrl_htse.show runs/htse_point-<time> --video         # and a video of every agent
    python -m torchrl_htse.show runs/htse_point-<time> --iteration 350 # the agents of an earlier evaluation
    python -m torchrl_htse.show zoo.pt --video --agents 0 3            # a zoo file, two agents
    python -m torchrl_htse.show --compare runs/htse_point-<a> runs/dvd_ppo_point-<b>
    python -m torchrl_htse.show runs/htse_point-<time> --timeline      # every agent at every evaluation
    python -m torchrl_htse.show runs/htse_point-<time> --archive       # its pyribs archive heatmap (extra [qd])
    python -m torchrl_htse.show --compare RUN_A RUN_B --archive        # two archives side by side

The agents are replayed deterministically on the run's evaluation seed (:meth:`Zoo.evaluate
<torchrl_htse.zoo.Zoo.evaluate>`), so the table and the pictures show the policies as they are in the zoo,
and the replayed returns are checked against the recorded ones. Everything is written to ``--out``
(default: ``RUN_DIR/show/``, or ``<zoo>-show/`` beside a zoo file).

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from torchrl_htse.experiment import PopulationConfig, make_population
    >>> from torchrl_htse.tasks import POINT
    >>> from torchrl_htse.zoo import export_population
    >>> population = make_population(PopulationConfig(num_agents=3, envs_per_agent=1, steps_per_iteration=8))
    >>> zoo = export_population(population, Path(tempfile.mkdtemp()) / "zoo.pt", task=POINT, eval_seed=1)
    >>> population.collector.shutdown()
    >>> shown = show(zoo, quiet=True)
    >>> sorted(p.name for p in shown.files)
    ['agents.csv', 'best_trajectories.png']
    >>> [row["agent"] for row in shown.table]
    [0, 1, 2]
    >>> show_archive(zoo, quiet=True).name  # the pyribs archive heatmap (extra [qd])
    'archive.png'
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    # set before MuJoCo is first imported: without a screen, render offscreen through EGL
    os.environ["MUJOCO_GL"] = "egl"

import argparse
import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_htse.experiment import TIMELINE, Evaluation, read_timeline, timeline_summary
from torchrl_htse.experiment._rundir import read_json
from torchrl_htse.experiment._timeline import format_changes
from torchrl_htse.objectives import trajectory_distance
from torchrl_htse.plotting import plot_best_trajectories, plot_reward_curves, plot_timeline, save_figure
from torchrl_htse.tasks import Task
from torchrl_htse.video import RenderUnavailable, frame_steps, tile_frames, trajectory_frames, write_video
from torchrl_htse.zoo import Zoo, export_run, load_population

__all__ = [
    "Shown",
    "agent_table",
    "episode_video",
    "format_table",
    "load_curves",
    "retention_line",
    "show",
    "show_archive",
    "show_archive_compare",
    "show_compare",
    "show_timeline",
]


def episode_video(
    task: Task,
    evaluation: Evaluation,
    agents: Sequence[int],
    *,
    max_frames: int = 120,
    size: int = 200,
    labels: Callable[[int], str] | None = None,
) -> tuple[np.ndarray, str]:
    """The evaluation episodes of ``agents`` side by side, ``[F, H, W, 3]``, and how they were drawn.

    The task's own :attr:`~torchrl_htse.tasks.Task.render` is used where it has one and it works here;
    otherwise the behaviour trajectories are animated with matplotlib, and the returned note says why.
    """
    agents = [int(a) for a in agents]
    if not agents:
        raise ValueError("agents must name at least one agent")
    n = evaluation.returns.shape[0]
    bad = [a for a in agents if not 0 <= a < n]
    if bad:
        raise ValueError(f"agents must be in [0, {n}), got {bad}")
    index = torch.tensor(agents)
    lengths = evaluation.lengths[index]
    steps = frame_steps(int(lengths.max()), max_frames)
    note = "animation of the behaviour trajectories (the task has no renderer)"
    frames = None
    if task.render is not None:
        try:
            frames = task.render(evaluation.rollout[index, 0], steps, size)
            note = "rendered by the task"
        except RenderUnavailable as error:
            note = f"animation of the behaviour trajectories: {error}"
    if frames is None:
        frames = trajectory_frames(task.draw, evaluation.positions[index], lengths, steps, size=size)
    names = [labels(a) if labels else f"agent {a}" for a in agents]
    return tile_frames(frames, names), note


@dataclass
class Shown:
    """What :func:`show` found and wrote."""

    zoo: Zoo
    evaluation: Evaluation  #: the agents replayed on the zoo's evaluation seed
    table: list[dict[str, Any]]  #: one row per agent (:func:`agent_table`)
    files: list[Path] = field(default_factory=list)  #: everything written
    video_note: str | None = None  #: how the video was drawn, where one was asked for


def _zoo_of(source: Path, iteration: int | None) -> tuple[Path, Path | None]:
    """The zoo file of ``source`` (a run directory or a zoo file) and the run directory, where there is one."""
    if source.is_file():
        if iteration is not None:
            raise ValueError(
                f"iteration: a zoo file holds one population; give the run directory, not {source}"
            )
        run = source.parent if (source.parent / "config.json").exists() else None
        return source, run
    if not (source / "config.json").exists():
        raise ValueError(f"{source} is neither a run directory (no config.json) nor a zoo file")
    if iteration is not None:
        zoo = source / f"zoo-{iteration}.pt"
        return (zoo if zoo.exists() else export_run(source, zoo, iteration=iteration)), source
    zoo = source / "zoo.pt"
    return (zoo if zoo.exists() else export_run(source, zoo)), source


def load_curves(run_dir: Path) -> tuple[torch.Tensor, torch.Tensor, list[tuple[int, list[int]]]] | None:
    """``(iterations [I], returns [I, N], mutations)`` from a run's ``eval.csv`` and ``selections.json``, or None."""
    path = run_dir / "eval.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns = sorted(
        (c for c in (rows[0] if rows else {}) if c.startswith("eval/return_agent")),
        key=lambda c: int(c.removeprefix("eval/return_agent")),
    )
    if not rows or not columns:
        return None
    iterations = torch.tensor([int(float(r["iteration"])) for r in rows])
    returns = torch.tensor([[float(r[c]) for c in columns] for r in rows])
    selections = run_dir / "selections.json"
    events = read_json(selections) if selections.exists() else []
    mutations = [(int(e["iteration"]), list(e["mutated"])) for e in events]
    return iterations, returns, mutations


def agent_table(zoo: Zoo, evaluation: Evaluation) -> list[dict[str, Any]]:
    """One row per agent: recorded and replayed return, success, route class, and the distance to the nearest other agent.

    The distance is between behaviour embeddings where the zoo records them (HTSE's selection embedding:
    cosine distance ``1 - cos``), else between behaviour trajectories (the sum over time of the distance
    between positions, as the diversity metrics measure it).
    """
    n = len(zoo.agents)
    if all(agent.embedding is not None for agent in zoo.agents):
        e = torch.nn.functional.normalize(torch.tensor([a.embedding for a in zoo.agents]), dim=-1)
        distance, kind = 1.0 - e @ e.T, "embedding"
    else:
        positions = evaluation.positions.float()
        distance, kind = trajectory_distance(positions, positions, pairwise=True), "trajectory"
    distance = distance + torch.diag(torch.full((n,), float("inf")))
    rows = []
    for i, agent in enumerate(zoo.agents):
        nearest = int(distance[i].argmin()) if n > 1 else None
        rows.append(
            {
                "agent": agent.index,
                "return": round(agent.return_, 3),
                "replayed": round(float(evaluation.returns[i]), 3),
                "success": agent.success,
                "route": agent.route,
                "nearest": nearest,
                f"{kind}_distance": None if nearest is None else round(float(distance[i, nearest]), 4),
            }
        )
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as an aligned text table (a column per key of the first row).

    Examples:
        >>> print(format_table([{"agent": 0, "return": -1.5}, {"agent": 1, "return": -20.25}]))
        agent  return
            0    -1.5
            1  -20.25
    """
    if not rows:
        return "(no agents)"
    keys = list(rows[0])
    cells = [[str(k) for k in keys]] + [["-" if r[k] is None else str(r[k]) for k in keys] for r in rows]
    widths = [max(len(row[j]) for row in cells) for j in range(len(keys))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells)


def _write_table(rows: list[dict[str, Any]], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def _figures(task: Task, evaluation: Evaluation, curves, out: Path, title: str) -> list[Path]:
    written = []
    if curves is not None:
        iterations, returns, mutations = curves
        written.append(
            save_figure(
                plot_reward_curves(
                    iterations, returns, mutations=mutations, signed_log_scale=True, title=title
                ),
                out / "reward_curves.png",
            )
        )
    if task.figures is not None:
        before = set(out.glob("*.png"))
        task.figures(evaluation, {}, lambda name: out / name)
        written += sorted(set(out.glob("*.png")) - before)
    else:
        figure = plot_best_trajectories(
            task.draw, evaluation.positions, evaluation.returns, k=5, lengths=evaluation.lengths, title=title
        )
        written.append(save_figure(figure, out / "best_trajectories.png"))
    return written


def show(
    source: str | Path,
    *,
    out: str | Path | None = None,
    iteration: int | None = None,
    video: bool = False,
    agents: Sequence[int] | None = None,
    video_format: str = "gif",
    max_frames: int = 120,
    size: int = 200,
    quiet: bool = False,
) -> Shown:
    """Figures, the agent table (``agents.csv``) and, with ``video``, ``video.gif`` of a run directory or a zoo file.

    Args:
        source: a run directory (its ``zoo.pt``, exported from its last checkpoint if missing) or a zoo file.

    Keyword Args:
        out: where to write (default ``RUN_DIR/show/``, or ``<zoo>-show/`` beside a zoo file).
        iteration: show the agents of this evaluation instead (a run directory that kept them).
        video: also write a video of ``agents`` side by side.
        agents: which agents the video shows (default: all).
        video_format: ``"gif"`` or ``"mp4"`` (MP4 needs ``imageio-ffmpeg``).
        max_frames: the most frames per video (long episodes are strided).
        size: pixels per agent panel.
        quiet: print nothing.
    """
    source = Path(source)
    if video_format not in ("gif", "mp4"):
        raise ValueError(f"video_format must be 'gif' or 'mp4', got {video_format!r}")
    if isinstance(size, bool) or not isinstance(size, int) or size < 16:
        raise ValueError(f"size must be an int >= 16 (pixels per agent panel), got {size!r}")
    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 2:
        raise ValueError(f"max_frames must be an int >= 2, got {max_frames!r}")
    if agents is not None and not video:
        raise ValueError("agents chooses the agents of the video: give video=True (--video) with it")
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"out must be a folder to write into; {out} is a file")
    zoo_path, run_dir = _zoo_of(source, iteration)
    if out is None:
        out = run_dir / "show" if source.is_dir() else source.with_name(f"{source.stem}-show")
    out = Path(out)
    zoo = load_population(zoo_path)
    task = zoo.task
    evaluation = zoo.evaluate()
    rows = agent_table(zoo, evaluation)
    title = f"{task.name}" + ("" if zoo.iteration is None else f", iteration {zoo.iteration}")
    curves = None if run_dir is None else load_curves(run_dir)
    shown = Shown(zoo, evaluation, rows)
    shown.files += _figures(task, evaluation, curves, out, title)
    shown.files.append(_write_table(rows, out / "agents.csv"))
    if video:
        chosen = list(range(len(zoo.agents))) if agents is None else [int(a) for a in agents]
        frames, shown.video_note = episode_video(
            task,
            evaluation,
            chosen,
            max_frames=max_frames,
            size=size,
            labels=lambda i: f"{i}: {evaluation.returns[i]:.0f}",
        )
        shown.files.append(write_video(frames, out / f"video.{video_format}"))
    if not quiet:
        mismatch = [
            r["agent"] for r in rows if abs(r["return"] - r["replayed"]) > 1e-3 * max(1.0, abs(r["return"]))
        ]
        print(
            f"{zoo_path}: {len(rows)} agents of {task.name}"
            + (f" at iteration {zoo.iteration}" if zoo.iteration is not None else "")
        )
        print(format_table(rows))
        if mismatch:
            print(
                f"note: agents {mismatch} replay to other returns than recorded (a non-deterministic environment?)"
            )
        if shown.video_note:
            print(f"video: {shown.video_note}")
        for path in shown.files:
            print(f"wrote {path}")
    return shown


def show_compare(
    run_a: str | Path, run_b: str | Path, *, out: str | Path | None = None, quiet: bool = False
) -> Path:
    """Two runs side by side in one figure, ``compare.png``: both reward curves on one axes, and each run's best
    trajectories; prints both agent tables. Default ``out``: ``compare-<a>-<b>/`` beside the first run."""
    from torchrl_htse.plotting import draw_background, plt

    runs = [Path(run_a), Path(run_b)]
    for run in runs:
        if not (run / "config.json").exists():
            raise ValueError(f"--compare takes two run directories; {run} has no config.json")
    out = Path(out) if out is not None else runs[0].parent / f"compare-{runs[0].name}-{runs[1].name}"
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.6, 1, 1]})
    for k, run in enumerate(runs):
        zoo = load_population(_zoo_of(run, None)[0])
        evaluation = zoo.evaluate()
        curves = load_curves(run)
        if curves is not None:
            iterations, returns, _ = curves
            plot_reward_curves(
                iterations,
                returns,
                signed_log_scale=True,
                ax=axes[0],
                label=run.name,
                color=f"C{k}",
                agent_lines=False,
            )
        ax = axes[1 + k]
        if zoo.task.figures is None:
            plot_best_trajectories(
                zoo.task.draw,
                evaluation.positions,
                evaluation.returns,
                k=5,
                lengths=evaluation.lengths,
                ax=ax,
            )
        else:
            draw_background(ax, None)
            plot_best_trajectories(
                None, evaluation.positions, evaluation.returns, k=5, lengths=evaluation.lengths, ax=ax
            )
        ax.set_title(run.name, fontsize=8)
        if not quiet:
            print(f"{run}:")
            print(format_table(agent_table(zoo, evaluation)))
    axes[0].set_title("median return (bands: interquartile range, all agents)", fontsize=9)
    path = save_figure(fig, out / "compare.png")
    if not quiet:
        print(f"wrote {path}")
    return path


ARCHIVE_KEYS = ("coverage", "qd_score", "normalized_qd_score", "max_return")


def _archive_of(source: Path, iteration: int | None):
    """``(zoo, archive, zoo_path, logged)``: the pyribs archive of a run or zoo, and the metrics the run logged
    for the same agents (``summary.json``'s final evaluation, for the final zoo of a run), or None."""
    from torchrl_htse.zoo import zoo_archive

    zoo_path, run_dir = _zoo_of(source, iteration)
    zoo = load_population(zoo_path)
    archive = zoo_archive(zoo)
    logged = None
    if run_dir is not None and zoo_path.name == "zoo.pt" and (run_dir / "summary.json").exists():
        final = read_json(run_dir / "summary.json").get("final", {})
        logged = {k: final[k] for k in ARCHIVE_KEYS if k in final} or None
    return zoo, archive, zoo_path, logged


def _scores_line(name: str, scores: dict[str, float]) -> str:
    return f"{name}: " + ", ".join(f"{k} {scores[k]:.6g}" for k in ARCHIVE_KEYS if k in scores)


def show_archive(
    source: str | Path, *, out: str | Path | None = None, iteration: int | None = None, quiet: bool = False
) -> Path:
    """``archive.png``: the heatmap (``ribs.visualize``) of the pyribs archive of a run or zoo file
    (:func:`torchrl_htse.zoo.zoo_archive`); prints its coverage, QD-score and best return beside the ones the run
    logged for the same agents. Needs the extra ``[qd]``. Default ``out`` as for :func:`show`.

    The module's example draws one.
    """
    from torchrl_htse.archive import archive_heatmap, archive_scores
    from torchrl_htse.plotting import plt

    source = Path(source)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"out must be a folder to write into; {out} is a file")
    zoo, archive, zoo_path, logged = _archive_of(source, iteration)
    if out is None:
        out = zoo_path.parent / "show" if source.is_dir() else source.with_name(f"{source.stem}-show")
    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    title = f"{zoo.task_name}: {source.name}" + (
        "" if zoo.iteration is None else f", iteration {zoo.iteration}"
    )
    archive_heatmap(archive, ax, background=zoo.task.draw, title=title)
    path = save_figure(fig, Path(out) / "archive.png")
    if not quiet:
        print(_scores_line(f"{zoo_path} as a pyribs archive", archive_scores(archive)))
        if logged is not None:
            print(_scores_line("logged in summary.json", logged))
        print(f"wrote {path}")
    return path


def show_archive_compare(
    run_a: str | Path, run_b: str | Path, *, out: str | Path | None = None, quiet: bool = False
) -> Path:
    """``compare_archive.png``: the pyribs archive heatmaps of two runs (or zoo files) side by side, on one colour
    scale; prints each one's scores. Needs the extra ``[qd]``. Default ``out`` as for :func:`show_compare`."""
    from torchrl_htse.archive import archive_heatmap, archive_scores
    from torchrl_htse.plotting import plt

    sources = [Path(run_a), Path(run_b)]
    built = [_archive_of(source, None) for source in sources]
    objectives = np.concatenate([archive.data("objective") for _, archive, _, _ in built])
    vmin, vmax = float(objectives.min()), float(objectives.max())
    out = Path(out) if out is not None else sources[0].parent / f"compare-{sources[0].name}-{sources[1].name}"
    fig, axes = plt.subplots(1, 2, figsize=(8.6, 3.6), gridspec_kw={"width_ratios": [1, 1.22]})
    for k, (ax, source, (zoo, archive, zoo_path, _)) in enumerate(zip(axes, sources, built)):
        archive_heatmap(
            archive, ax, background=zoo.task.draw, title=source.name, vmin=vmin, vmax=vmax, colorbar=k == 1
        )
        if not quiet:
            print(_scores_line(f"{zoo_path} as a pyribs archive", archive_scores(archive)))
    path = save_figure(fig, out / "compare_archive.png")
    if not quiet:
        print(f"wrote {path}")
    return path


def _selection_iterations(run_dir: Path) -> list[int]:
    path = run_dir / "selections.json"
    return sorted({int(e["iteration"]) for e in read_json(path)}) if path.exists() else []


def retention_line(summary: dict[str, Any]) -> str:
    """The trained population's routes and goal in a line, from :func:`timeline_summary`.

    Examples:
        >>> retention_line({"successful_route_classes_ever": 3, "successful_route_classes_final": 1,
        ...     "retention": 1 / 3, "evaluations": 30, "evaluations_with_success": 12})
        'successful route classes: 3 ever, 1 at the end (retention 0.33); an agent at the goal at 12 of 30 evaluations'
    """
    parts = []
    if summary["successful_route_classes_ever"] is not None:
        retention = summary["retention"]
        parts.append(
            f"successful route classes: {summary['successful_route_classes_ever']} ever, "
            f"{summary['successful_route_classes_final']} at the end"
            + ("" if retention is None else f" (retention {retention:.2f})")
        )
    if summary["evaluations_with_success"] is not None:
        parts.append(
            f"an agent at the goal at {summary['evaluations_with_success']} of {summary['evaluations']} evaluations"
        )
    return "; ".join(parts) or f"{summary['evaluations']} evaluations (the task has no success test)"


def show_timeline(run_dir: str | Path, *, out: str | Path | None = None, quiet: bool = False) -> Path:
    """``timeline.png`` of a run from its ``timeline.csv`` (:func:`~torchrl_htse.plotting.plot_timeline`, the
    selections from ``selections.json``); prints the trained population's retention and, per agent slot, the
    evaluations where its route, success or agent changed. Default ``out``: ``RUN_DIR/show/``.

    Examples:
        >>> import tempfile
        >>> from torchrl_htse.experiment._timeline import append_rows
        >>> run = Path(tempfile.mkdtemp())
        >>> append_rows(run / "timeline.csv", [{"iteration": i, "phase": "eval", "agent": 0, "return": -1.0,
        ...     "success": i > 10, "route": "above", "born": 0, "origin": "initial"} for i in (10, 20)])
        >>> show_timeline(run, quiet=True).name
        'timeline.png'
    """
    run_dir = Path(run_dir)
    path = run_dir / TIMELINE
    if not path.exists():
        raise ValueError(f"{run_dir} has no {TIMELINE} (runs write it at every evaluation)")
    rows = read_timeline(path)
    if not rows:
        raise ValueError(f"{path} holds no rows yet")
    out = Path(out) if out is not None else run_dir / "show"
    figure = plot_timeline(rows, selections=_selection_iterations(run_dir), title=run_dir.name)
    written = save_figure(figure, out / "timeline.png")
    if not quiet:
        print(f"{run_dir}: {retention_line(timeline_summary(rows))}")
        print(format_changes(rows))
        print(f"wrote {written}")
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchrl_htse.show", description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, nargs="?", help="a run directory or a zoo file")
    parser.add_argument(
        "--compare", type=Path, nargs=2, metavar=("RUN_A", "RUN_B"), help="two runs side by side"
    )
    parser.add_argument("--out", type=Path, default=None, help="where to write (default: RUN_DIR/show)")
    parser.add_argument("--iteration", type=int, default=None, help="the agents of this evaluation")
    parser.add_argument("--video", action="store_true", help="also write a video of the agents side by side")
    parser.add_argument(
        "--agents", type=int, nargs="+", default=None, help="the agents in the video (default all)"
    )
    parser.add_argument("--format", choices=("gif", "mp4"), default="gif", help="video file type")
    parser.add_argument("--max-frames", type=int, default=120, help="the most frames of the video")
    parser.add_argument("--size", type=int, default=200, help="pixels per agent panel")
    parser.add_argument(
        "--timeline",
        action="store_true",
        help="only the timeline: every agent at every evaluation, from the run's timeline.csv",
    )
    parser.add_argument(
        "--archive",
        action="store_true",
        help="only the pyribs archive heatmap (archive.png; with --compare: both side by side); needs [qd]",
    )
    args = parser.parse_args(argv)
    if (args.source is None) == (args.compare is None):
        parser.error("give either SOURCE or --compare RUN_A RUN_B")
    torch.set_num_threads(1)
    try:
        if args.archive and args.compare is not None:
            show_archive_compare(*args.compare, out=args.out)
        elif args.archive:
            show_archive(args.source, out=args.out, iteration=args.iteration)
        elif args.compare is not None:
            show_compare(*args.compare, out=args.out)
        elif args.timeline:
            show_timeline(args.source, out=args.out)
        else:
            show(
                args.source,
                out=args.out,
                iteration=args.iteration,
                video=args.video,
                agents=args.agents,
                video_format=args.format,
                max_frames=args.max_frames,
                size=args.size,
            )
    except (ValueError, ImportError) as error:
        raise SystemExit(f"error: {error}") from None


if __name__ == "__main__":
    main()
