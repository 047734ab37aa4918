"""What a study is: runs of recipe scripts, each with its flags and its own folder."""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def find_run(folder: Path) -> Path | None:
    """The recipe's run directory under ``folder`` (the newest one holding ``config.json``), or None.

    Examples:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> find_run(folder) is None
        True
        >>> (folder / "dvd_ppo_point-20260101-000000").mkdir()
        >>> _ = (folder / "dvd_ppo_point-20260101-000000" / "config.json").write_text("{}")
        >>> find_run(folder).name
        'dvd_ppo_point-20260101-000000'
    """
    runs = sorted(p.parent for p in Path(folder).glob("*/config.json"))
    return runs[-1] if runs else None


def relative_to(path: Path, root: Path) -> Path:
    """``path`` relative to ``root`` when it lies inside it (what the recipes save: keep it portable)."""
    try:
        return path.resolve().relative_to(root.resolve())
    except ValueError:
        return path


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: ``python SCRIPT *ARGS --runs FOLDER --no-progress``.

    Args:
        name: how progress lines and reports name it (``"DvD-PPO seed 0"``).
        script: the recipe script.
        folder: the run's own folder; the recipe's run directory goes under it (made absolute from the
            current directory).
        args: the recipe's flags for a fresh run; a resumed run takes its saved config instead.
        expect: values an existing run's ``config.json`` must have (a run made with another budget is
            refused, not resumed or counted).

    Examples:
        >>> spec = RunSpec("DvD-PPO seed 0", Path("recipes/dvd_ppo.py"), Path("/tmp/study/seed0"),
        ...                args=("--seed", "0"), expect={"seed": 0})
        >>> spec.command("python", Path("/tmp"))
        ['python', 'recipes/dvd_ppo.py', '--seed', '0', '--runs', 'study/seed0', '--no-progress']
        >>> spec.command("python", Path("/tmp"), resume=Path("/tmp/study/seed0/dvd-1"))[2:]
        ['--resume', 'study/seed0/dvd-1', '--no-progress']
    """

    name: str
    script: Path
    folder: Path
    args: tuple[str, ...] = ()
    expect: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if isinstance(self.args, str | bytes):  # tuple("--seed 0") would be its characters
            raise ValueError(
                f"args must be a sequence of flags, e.g. ('--seed', '0'), not one string, got {self.args!r}"
            )
        object.__setattr__(self, "script", Path(self.script))
        object.__setattr__(self, "folder", Path(self.folder).absolute())
        object.__setattr__(self, "args", tuple(str(a) for a in self.args))
        object.__setattr__(self, "expect", dict(self.expect))

    def command(self, python: str, root: Path, resume: Path | None = None) -> list[str]:
        """The command line of a fresh run, or of the resumed run directory ``resume`` (paths under ``root``
        relative to it)."""
        if resume is not None:
            return [python, str(self.script), "--resume", str(relative_to(resume, root)), "--no-progress"]
        runs = str(relative_to(self.folder, root))
        return [python, str(self.script), *self.args, "--runs", runs, "--no-progress"]

    def finished(self) -> Path | None:
        """The run directory if the run has finished (its ``summary.json`` exists), else None."""
        run = find_run(self.folder)
        return run if run is not None and (run / "summary.json").exists() else None

    def conflicts(self) -> dict[str, tuple[Any, Any]]:
        """``{key: (saved, expected)}`` where an existing run's config differs from :attr:`expect`; a key the
        saved config lacks (a run made before the recipe had that field) is saved as :data:`ABSENT`."""
        run = find_run(self.folder)
        if run is None or not self.expect:
            return {}
        config = json.loads((run / "config.json").read_text())
        return {k: (config.get(k, ABSENT), v) for k, v in self.expect.items() if config.get(k, ABSENT) != v}


#: what :meth:`RunSpec.conflicts` reports as saved for a field the run's config does not have
ABSENT = "(not in the run's config: made before the recipe had this field)"


@dataclass(frozen=True)
class Study:
    """Runs to do, each in its own folder, with the python and working directory every recipe runs with.

    Args:
        runs: the runs; folders and names must be distinct.
        root: the recipes' working directory (the repository root; on a Ray cluster it must be at the
            same path on every node).
        python: the interpreter of every run (default: this one; on a cluster the same path on every node).

    Examples:
        >>> study = Study([RunSpec(f"seed {s}", Path("recipes/dvd_ppo.py"), Path(f"/tmp/s/seed{s}"))
        ...                for s in range(2)], root=Path("/tmp"))
        >>> [spec.name for spec in study.runs]
        ['seed 0', 'seed 1']
        >>> Study([study.runs[0], study.runs[0]], root=Path("/tmp"))
        Traceback (most recent call last):
        ...
        ValueError: runs must have distinct folders; twice: ['/tmp/s/seed0']
    """

    runs: Sequence[RunSpec]
    root: Path
    python: str = sys.executable

    def __post_init__(self) -> None:
        if isinstance(self.runs, RunSpec) or not isinstance(self.runs, Sequence):
            raise ValueError(f"runs must be a sequence of RunSpec, got {type(self.runs).__name__}")
        wrong = sorted({type(r).__name__ for r in self.runs if not isinstance(r, RunSpec)})
        if wrong:
            raise ValueError(f"runs must be a sequence of RunSpec, it holds {', '.join(wrong)}")
        object.__setattr__(self, "runs", tuple(self.runs))
        object.__setattr__(self, "root", Path(self.root).absolute())
        for what, values in (
            ("folders", [str(r.folder) for r in self.runs]),
            ("names", [r.name for r in self.runs]),
        ):
            twice = sorted({v for v in values if values.count(v) > 1})
            if twice:
                raise ValueError(f"runs must have distinct {what}; twice: {twice}")

    def check(self) -> None:
        """Refuse a study whose existing runs were made with other settings than their :attr:`RunSpec.expect`.

        Raises:
            ValueError: naming each such run, what it saved and what was asked.
        """
        differ = {str(find_run(r.folder)): r.conflicts() for r in self.runs if r.conflicts()}
        if differ:
            lines = "\n".join(f"  {run}: {c}" for run, c in differ.items())
            raise ValueError(
                f"runs were made with another budget or settings (saved, asked); use another output folder:\n{lines}"
            )
