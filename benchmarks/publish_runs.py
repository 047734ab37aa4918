"""Copy finished run directories into ``benchmarks/results/`` the way results are kept: stripped to what the
tables and pages read.

A run directory (a folder with a ``config.json``) keeps only these files, each for what reads it:

* ``config.json``: the budget and settings (``compare.py``'s table and its budget check,
  ``route_retention.py``);
* ``summary.json``: the final metrics, routes and commit of every table (``compare.py``, ``sweep.py``,
  ``equal_tuning.py``);
* ``eval.csv``: the median-agent curve and the success before a final recall (``compare.py``), the reward
  curves of ``python -m torchrl_htse.show``;
* ``data.csv``: the data policy's frames in ``compare.py``'s frame count (HTSE);
* ``timeline.csv``: ``route_retention.py`` and ``show --timeline``;
* ``selections.json`` without its raw arrays: per event the slots (``iteration``, ``kept``, ``mutated``,
  ``restored``, ``recall``: the timeline's lineage and the selections on the curves) and the event's single
  numbers, and the agents' ``returns`` in runs whose config has a ``selection_interval`` (HTSE's: what
  ``selection_flow.py`` reads); the embeddings, the new codes (``new_z``) and QD-PPO's records of every
  iteration (``selected``, ``replacements``, ``returns``, ``novelty``, ``quality``, ``diversity``; their
  best and mean are in ``selections.csv``) go, and the events are written one to a line;
* ``selections.csv``: each selection's numbers (``select/...``), small;
* ``archive.csv``: MAP-Elites' elites, their descriptors and returns without their parameters (the
  comparison's archive heatmaps; ``archive.pkl`` with the parameters stays out);
* one figure (none with ``--no-figures``, for sweeps and ablations, whose tables read none), the first of
  ``figures/best_trajectories.png`` (POINT, MAZE) and ``figures/speeds.png``
  (the intersection), which ``compare.py`` puts side by side in ``best5_trajectories.png``,
  ``figures/timeline.png`` and ``figures/archive.png`` (MAP-Elites);
* ``zoo.pt`` only with ``--keep-zoo``, for runs a page shows a video of; and any file of a run that a
  Markdown page of the repository (``README.md``, ``docs/``, ``benchmarks/``) names by its path.

Everything else in a run directory stays out: ``checkpoints/``, ``metrics.csv`` (the per-iteration
training log), ``embedding.csv``, the other figures, ``show/`` and ``zoo.pt`` (``.gitignore`` lists these
kinds; a zoo that a page needs is added with ``git add -f``). Files outside the run directories (a
comparison's tables and figures, ``jobs.json``, each seed's ``log.txt`` and ``wall_time.json``) are copied
as they are, but for checkpoints.

In the text files (JSON, CSV, Markdown, logs) the paths a run recorded (its ``run_dir`` and ``runs``
folder, and ``SOURCE`` itself, also as the recipes wrote it relative to the checkout they ran in, when that
is another git worktree) become their new place relative to the repository, the interpreter's absolute path
becomes ``python`` and its installation ``<python>``, so the records name where they now live.

    python benchmarks/publish_runs.py out/point_runs benchmarks/results/htse_point_threads
    python benchmarks/publish_runs.py --strip benchmarks/results/compare_maze   # published runs, in place
    python benchmarks/publish_runs.py --finished-only out/study benchmarks/results/study   # a study in progress
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TEXT = {".json", ".csv", ".md", ".txt", ".log"}
#: the files of a run directory that are published, by their path in it
KEPT = (
    "config.json",
    "summary.json",
    "eval.csv",
    "data.csv",
    "timeline.csv",
    "selections.json",
    "selections.csv",
    "archive.csv",
)
#: the run's one figure: the first of these it has
FIGURES = (
    "figures/best_trajectories.png",
    "figures/speeds.png",
    "figures/timeline.png",
    "figures/archive.png",
)
ZOO = "zoo.pt"
#: what a published ``selections.json`` event keeps besides its single numbers (and strings, booleans, nulls)
SELECTION_FIELDS = ("iteration", "kept", "mutated", "restored", "recall")
#: the config field of the runs whose selection events keep the agents' ``returns`` too (HTSE's)
RETURNS_WITH = "selection_interval"
#: the pages whose file paths keep a run's file (a video's zoo, a figure the docs show)
PAGES = ("README.md", "docs/**/*.md", "benchmarks/**/*.md")


def publish(
    source: Path, dest: Path, *, keep_zoo: bool = False, figures: bool = True, finished_only: bool = False
) -> list[Path]:
    """Copies ``source`` to ``dest``, each run directory stripped to what is published (see the module's
    docstring; without its figure where ``figures`` is False) and absolute paths rewritten; returns the files
    written. With ``finished_only``, a run without its ``summary.json`` is left out with the folder a study
    gave it (its attempts' ``log.txt`` and ``wall_time.json``): what a study in progress has finished is kept,
    and the study, run again on a copy of ``dest``, skips those runs and runs the rest."""
    source, dest = source.resolve(), dest.resolve()
    if not source.is_dir():
        raise SystemExit(f"source: {source} is not a folder")
    try:
        shown = str(dest.relative_to(ROOT))
    except ValueError:
        shown = str(dest)
    roots = [ROOT, *([] if (checkout := _checkout(source)) in (None, ROOT) else [checkout])]
    # this repository, and the checkout the runs were made in (a git worktree) if another: the runs' folder
    # as the recipes wrote it (relative to their checkout), the interpreter, then the roots themselves
    common = [(str(source), shown)]
    common += [(f"{source.relative_to(r)}/", f"{shown}/") for r in roots if source.is_relative_to(r)]
    common += [(f"{sys.executable} ", "python ")] + [(f"{root}/", "") for root in roots]
    common.append((f"{sys.base_prefix}/", "<python>/"))  # the interpreter's own files, in tracebacks
    runs = _run_dirs(source)
    unfinished = (
        [_study_folder(r, source) for r in runs if not (r / "summary.json").exists()] if finished_only else []
    )
    runs = [run for run in runs if not any(run.is_relative_to(folder) for folder in unfinished)]
    recorded = {run: _recorded_paths(run, Path(shown) / run.relative_to(source)) for run in runs}
    pages = markdown_pages()
    written = []
    for path in sorted(source.rglob("*")):
        relative = path.relative_to(source)
        if "checkpoints" in relative.parts or not path.is_file():
            continue
        if any(path.is_relative_to(folder) for folder in unfinished):
            continue
        run = _run_of(path, runs)
        target = dest / relative
        if run is not None and not published(
            run, path.relative_to(run), keep_zoo=keep_zoo, figures=figures, pages=pages, at=target
        ):
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix in TEXT:
            text = path.read_text()
            pairs = [replaced for run_dir, replaced in recorded.items() if run_dir in path.parents]
            for old, new in [pair for pairs_ in pairs for pair in pairs_] + common:
                text = text.replace(old, new)
            if run is not None and path.relative_to(run) == Path("selections.json"):
                text = published_selections(text, run)
            target.write_text(text)
        else:
            shutil.copy2(path, target)
        written.append(target)
    return written


def strip(folder: Path, *, keep_zoo: bool = False, figures: bool = True) -> list[Path]:
    """Strip the run directories under ``folder`` in place to what is published; returns the files removed
    (a ``selections.json`` rewritten without its raw arrays is not among them). Stripping twice removes
    nothing more."""
    folder = folder.resolve()
    runs, pages = _run_dirs(folder), markdown_pages()
    removed = []
    for path in sorted(folder.rglob("*")):
        run = _run_of(path, runs)
        if run is None or not path.is_file():
            continue
        relative = path.relative_to(run)
        if not published(run, relative, keep_zoo=keep_zoo, figures=figures, pages=pages):
            path.unlink()
            removed.append(path)
        elif relative == Path("selections.json"):
            text = path.read_text()
            if (stripped := published_selections(text, run)) != text:
                path.write_text(stripped)
    for path in sorted(folder.rglob("*"), key=lambda p: -len(p.parts)):  # the folders emptied, deepest first
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    return removed


def published(
    run: Path,
    relative: Path,
    *,
    keep_zoo: bool = False,
    figures: bool = True,
    pages: list[tuple[Path, str]] | None = None,
    at: Path | None = None,
) -> bool:
    """Whether the file ``relative`` of run directory ``run`` is published: one of :data:`KEPT`, the run's
    figure (the first of :data:`FIGURES` it has; none without ``figures``), its zoo with ``keep_zoo``, or a file one of ``pages``
    (``(page, text)``, default :func:`markdown_pages`) names by its path, where it lies or is published (``at``)."""
    name = relative.as_posix()
    if name in KEPT or (keep_zoo and name == ZOO):
        return True
    if figures and name in FIGURES and name == next(f for f in FIGURES if (run / f).is_file()):
        return True
    return _named(at or run / relative, markdown_pages() if pages is None else pages)


def published_selections(text: str, run: Path) -> str:
    """The published text of run directory ``run``'s ``selections.json``, whose text is ``text``: without
    raw arrays (:func:`strip_selections`), the returns where the run's config has :data:`RETURNS_WITH`."""
    returns = RETURNS_WITH in json.loads((run / "config.json").read_text())
    return selections_text(strip_selections(json.loads(text), returns=returns))


def strip_selections(events: list[dict[str, Any]], *, returns: bool = True) -> list[dict[str, Any]]:
    """The selection events without their raw arrays: :data:`SELECTION_FIELDS`, the single values and, with
    ``returns``, the agents' returns.

    Examples:
        >>> event = {"iteration": 50, "kept": [0], "mutated": [1], "returns": [-30.0, -140.0],
        ...          "embeddings": [[0.1, 0.2], [0.3, 0.4]], "new_z": {"1": [0.5]}, "log_det": -9.0}
        >>> strip_selections([event])
        [{'iteration': 50, 'kept': [0], 'mutated': [1], 'returns': [-30.0, -140.0], 'log_det': -9.0}]
        >>> strip_selections([event], returns=False)
        [{'iteration': 50, 'kept': [0], 'mutated': [1], 'log_det': -9.0}]
    """
    fields = (*SELECTION_FIELDS, "returns") if returns else SELECTION_FIELDS
    return [
        {k: v for k, v in event.items() if k in fields or not isinstance(v, list | dict)} for event in events
    ]


def selections_text(events: list[dict[str, Any]]) -> str:
    """A published ``selections.json``: the JSON array with one event to a line."""
    lines = [json.dumps(event, separators=(",", ":")) for event in events]
    return "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"


def markdown_pages() -> list[tuple[Path, str]]:
    """The repository's Markdown pages and their text."""
    found = {page for pattern in PAGES for page in ROOT.glob(pattern) if page.is_file()}
    return [(page, page.read_text(errors="replace")) for page in sorted(found)]


def _named(path: Path, pages: list[tuple[Path, str]]) -> bool:
    """Whether a page names ``path`` (inside the repository): from the repository's root or from its folder."""
    path = path.resolve()
    if not path.is_relative_to(ROOT):
        return False
    shown = path.relative_to(ROOT).as_posix()
    return any(
        shown in text or Path(os.path.relpath(path, page.parent)).as_posix() in text for page, text in pages
    )


def _run_of(path: Path, runs: list[Path]) -> Path | None:
    """The run directory ``path`` lies in, or None (the innermost, were runs nested)."""
    inside = [run for run in runs if run in path.parents]
    return max(inside, key=lambda run: len(run.parts)) if inside else None


def _checkout(source: Path) -> Path | None:
    """The root of the git checkout holding ``source``, or None outside one."""
    result = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], cwd=source, capture_output=True, text=True, check=False
    )
    return Path(result.stdout.strip()).resolve() if result.returncode == 0 else None


def _run_dirs(source: Path) -> list[Path]:
    """The run directories under ``source`` (the folders holding a ``config.json``)."""
    return [path.parent for path in source.rglob("config.json") if "checkpoints" not in path.parts]


def _study_folder(run: Path, source: Path) -> Path:
    """The folder a study gave ``run`` (its parent, which holds the attempts' log), or ``run`` itself where that
    parent is ``source`` or above it."""
    return run.parent if run.parent != source and run.parent.is_relative_to(source) else run


def _recorded_paths(run: Path, new: Path) -> list[tuple[str, str]]:
    """``(recorded, new)`` for the run directory and runs folder that ``run`` wrote into its files."""
    pairs = []
    summary = run / "summary.json"
    if summary.exists():
        recorded = json.loads(summary.read_text()).get("run_dir")
        if recorded:
            pairs.append((recorded, str(new)))
    runs = json.loads((run / "config.json").read_text()).get("runs")
    if runs and Path(runs).is_absolute():
        pairs.append((runs, str(new.parent)))
    return sorted(pairs, key=lambda pair: -len(pair[0]))  # the longer path first: it contains the other


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, nargs="?", help="a folder of run directories (or one)")
    parser.add_argument("dest", type=Path, nargs="?", help="where they go, e.g. benchmarks/results/<name>")
    parser.add_argument(
        "--strip",
        type=Path,
        nargs="+",
        metavar="FOLDER",
        help="strip the published runs under FOLDER in place",
    )
    parser.add_argument(
        "--keep-zoo", action="store_true", help="keep each run's zoo.pt (a page shows its video)"
    )
    parser.add_argument(
        "--no-figures",
        action="store_true",
        help="keep no run's figure (sweeps, ablations: their tables read none; a page's figure stays)",
    )
    parser.add_argument(
        "--finished-only",
        action="store_true",
        help="leave out the runs without a summary.json and their attempts' records (a study in progress)",
    )
    args = parser.parse_args(argv)
    figures = not args.no_figures
    if args.strip:
        if args.source is not None:
            parser.error("--strip takes folders of published runs, not SOURCE DEST")
        for folder in args.strip:
            removed = strip(folder, keep_zoo=args.keep_zoo, figures=figures)
            print(f"removed {len(removed)} files under {folder}")
        return
    if args.source is None or args.dest is None:
        parser.error("give SOURCE and DEST, or --strip FOLDER")
    written = publish(
        args.source, args.dest, keep_zoo=args.keep_zoo, figures=figures, finished_only=args.finished_only
    )
    print(f"wrote {len(written)} files under {args.dest}")


if __name__ == "__main__":
    main()
