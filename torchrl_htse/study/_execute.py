"""One attempt at one run, in whichever process runs it (a thread of the driver, a Ray worker)."""

from __future__ import annotations

import ctypes
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ._spec import RunSpec, find_run

#: per run folder: the recipe's process wall time in seconds, summed over attempts
WALL_TIME = "wall_time.json"
#: seconds between updates of ``wall_time.json`` while a recipe runs: a driver killed mid-run loses at most this
WALL_TIME_EVERY = 30.0
#: lines of a failed run's log that its error shows
TAIL_LINES = 20

_PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None


class RunFailed(RuntimeError):
    """A recipe exited with a non-zero code (or a signal); the message names the run, the code and the log."""


@dataclass(frozen=True)
class Attempt:
    """What one attempt did: the run directory, whether it resumed or found the run finished, where, how long."""

    run_dir: Path | None
    resumed: bool
    skipped: bool
    host: str
    wall_time_s: float


def _die_with_parent(parent: int) -> None:
    """In the recipe's process before it starts: be killed when the thread that started it dies.

    A killed Ray worker (or driver) must not leave its recipe running on, writing into a folder that the
    retry resumes.
    """
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)


def _wall_time(folder: Path) -> float:
    """The wall time the earlier attempts at this run wrote (0 for the first)."""
    path = folder / WALL_TIME
    return json.loads(path.read_text())["wall_time_s"] if path.exists() else 0.0


def _write_wall_time(folder: Path, seconds: float) -> None:
    path, tmp = folder / WALL_TIME, folder / f".{WALL_TIME}.tmp"
    tmp.write_text(json.dumps({"wall_time_s": seconds}) + "\n")
    os.replace(tmp, path)


def _wait_counting(process: subprocess.Popen, folder: Path, before: float, started: float) -> int:
    """Wait for the recipe, writing ``before`` + its time so far to ``wall_time.json`` every
    :data:`WALL_TIME_EVERY` seconds, so an attempt whose driver is killed still counts; the return code."""
    try:
        while True:
            try:
                return process.wait(timeout=WALL_TIME_EVERY)
            except subprocess.TimeoutExpired:
                _write_wall_time(folder, before + time.perf_counter() - started)
    except BaseException:  # as subprocess.run does: an interrupted driver does not leave its recipe running
        process.kill()
        process.wait()
        raise


def run_attempt(
    spec: RunSpec, root: str, python: str, attempt: int = 1, *, threads: int | None = None
) -> Attempt:
    """Run ``spec`` once: fresh, resumed from its run directory's checkpoint, or not at all if it has finished.

    Args:
        spec: the run.
        root: the recipe's working directory.
        python: the interpreter.
        attempt: which attempt this is (written in ``log.txt``).

    Keyword Args:
        threads: the recipe's ``OMP_NUM_THREADS`` (its share of the cores); None inherits this process's.

    Raises:
        FileNotFoundError: if ``root``, ``python`` or the run's folder is missing on this machine (on a
            cluster: the node lacks the repository, the venv, or the shared file system).
        RunFailed: if the recipe exits with a non-zero code; the message has the end of its log.
    """
    host = socket.gethostname()
    for what, path in (
        ("repository root", Path(root)),
        ("python", Path(python)),
        ("run folder", spec.folder),
    ):
        if not path.exists():
            raise FileNotFoundError(
                f"{spec.name}: {what} {path} does not exist on {host}; every node needs the repository and "
                "venv at the same path and the output folder on a shared file system (docs/scale-out.md)"
            )
    run = find_run(spec.folder)
    if run is not None and (run / "summary.json").exists():
        return Attempt(run, resumed=False, skipped=True, host=host, wall_time_s=0.0)
    command = spec.command(python, Path(root), resume=run)
    log_path = spec.folder / "log.txt"
    before = _wall_time(spec.folder)
    started = time.perf_counter()
    with open(log_path, "a") as log:
        log.write(
            f"## attempt {attempt} on {host} at {time.strftime('%Y-%m-%d %H:%M:%S')}: {' '.join(command)}\n"
        )
        log.flush()
        process = subprocess.Popen(
            command,
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=root,
            env=None if threads is None else {**os.environ, "OMP_NUM_THREADS": str(threads)},
            preexec_fn=functools.partial(_die_with_parent, os.getpid()),
        )
        returncode = _wait_counting(process, spec.folder, before, started)
    elapsed = time.perf_counter() - started
    _write_wall_time(spec.folder, before + elapsed)
    if returncode != 0:
        tail = log_path.read_text().strip().splitlines()[-TAIL_LINES:]
        raise RunFailed(
            f"{spec.name} exited with code {returncode} after {elapsed:.0f} s on {host} ({log_path}):\n"
            + "\n".join(tail)
        )
    return Attempt(
        find_run(spec.folder), resumed=run is not None, skipped=False, host=host, wall_time_s=elapsed
    )
