"""Copy finished run directories into ``benchmarks/results/`` the way results are kept: without checkpoints.

Every file under ``SOURCE`` is copied to ``DEST`` except ``checkpoints/`` folders; in the text files
(JSON, CSV, Markdown, logs) the paths a run recorded (its ``run_dir`` and ``runs`` folder, and
``SOURCE`` itself, also as the recipes wrote it relative to the checkout they ran in, when that is another
git worktree) become their new place relative to the repository, the interpreter's absolute path becomes
``python`` and its installation ``<python>``, so the records name where they now live.

    python benchmarks/publish_runs.py /tmp/point_runs benchmarks/results/htse_point_threads
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEXT = {".json", ".csv", ".md", ".txt", ".log"}


def publish(source: Path, dest: Path) -> list[Path]:
    """Copies ``source`` to ``dest`` without checkpoints, rewriting absolute paths; returns the files written."""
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
    recorded = {run: _recorded_paths(run, Path(shown) / run.relative_to(source)) for run in _run_dirs(source)}
    written = []
    for path in sorted(source.rglob("*")):
        relative = path.relative_to(source)
        if "checkpoints" in relative.parts or not path.is_file():
            continue
        target = dest / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix in TEXT:
            text = path.read_text()
            runs = [replaced for run, replaced in recorded.items() if run in path.parents]
            for old, new in [pair for pairs in runs for pair in pairs] + common:
                text = text.replace(old, new)
            target.write_text(text)
        else:
            shutil.copy2(path, target)
        written.append(target)
    return written


def _checkout(source: Path) -> Path | None:
    """The root of the git checkout holding ``source``, or None outside one."""
    result = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], cwd=source, capture_output=True, text=True, check=False
    )
    return Path(result.stdout.strip()).resolve() if result.returncode == 0 else None


def _run_dirs(source: Path) -> list[Path]:
    """The run directories under ``source`` (the folders holding a ``config.json``)."""
    return [path.parent for path in source.rglob("config.json") if "checkpoints" not in path.parts]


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="a folder of run directories (or one)")
    parser.add_argument("dest", type=Path, help="where they go, e.g. benchmarks/results/<name>")
    args = parser.parse_args()
    written = publish(args.source, args.dest)
    print(f"wrote {len(written)} files under {args.dest}")


if __name__ == "__main__":
    main()
