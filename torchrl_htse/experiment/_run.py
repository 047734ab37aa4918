"""A recipe run: run directory, CSV and TorchRL-logger logging, progress bar, checkpoints and resume."""

from __future__ import annotations

import dataclasses
import os
import random
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from torchrl_htse._cores import THREADS_ENV, CoreShare

from ._config import PopulationConfig, config_from_dict
from ._loggers import RunLoggers, logger_names, require_packages
from ._rundir import RunDirectory, read_json, truncate_rows
from ._threads import torch_threads

CHECKPOINT = "last.pt"


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and Python's ``random`` from one seed."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (seeds the global generator that libraries draw from)
    random.seed(seed)


def rng_state() -> dict[str, Any]:
    """The global RNG states (torch, numpy, random), for checkpoints."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate()}  # noqa: NPY002


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["random"])


class RecipeRun:
    """One run of a recipe: where it writes, what it logs, how it resumes.

    * a fresh run validates the config, then creates ``cfg.runs/<name>_<task>-<time>/`` and writes ``config.json``;
    * ``cfg.resume = <run dir>`` reopens that directory, takes its saved config (the command line's
      other flags are ignored, so the resumed run is the same run) and :meth:`resume_state` returns its
      last checkpoint; CSV rows (metrics, evaluations, selections) logged after that checkpoint are
      dropped, so curves do not repeat;
    * :meth:`log` appends to ``metrics.csv`` (training) or ``eval.csv`` (evaluations), and sends the same
      scalars, under the CSV's column names, to the TorchRL loggers ``cfg.logger`` names (``tensorboard``,
      ``wandb``, ``mlflow``; ``cfg.wandb`` is ``--logger wandb``), which also get the config as hyperparameters
      and, at :meth:`close`, the figures written through :meth:`figure_path` (:class:`RunLoggers`); a backend
      whose package is missing fails before the run directory is made, saying what to ``pip install``;
    * :meth:`save` writes the checkpoint atomically, with its hash; :meth:`restore` also writes one at the
      start of the population stage, so that a run killed anywhere resumes exactly;
    * :meth:`timed` adds a block's wall time to :attr:`seconds` (collection is timed by :meth:`iterations`),
      which the report writes to ``summary.json``: where a run's time went;
    * used as a context manager (``with RecipeRun(cfg, "htse") as run:``) it closes its loggers at the end,
      and an error that stops the run says in which stage and at which iteration, and what to resume from.

    Args:
        cfg: the recipe's configuration.
        name: the algorithm's name (e.g. ``"htse"``); the run directory is ``<name>_<task>-<time>``.
    """

    def __init__(self, cfg: PopulationConfig, name: str) -> None:
        if cfg.resume is not None:
            path = Path(cfg.resume)
            if not (path / "config.json").exists():
                raise ValueError(f"resume must be a run directory holding config.json, got {str(path)!r}")
            saved = read_json(path / "config.json")
            if not isinstance(saved, dict):
                raise ValueError(
                    f"{path / 'config.json'} must hold a JSON object, got {type(saved).__name__}"
                )
            saved["resume"] = str(path)
            saved["progress"] = cfg.progress
            saved["threads"] = cfg.threads  # the machine's, not the run's: a resume elsewhere takes its own
            cfg = config_from_dict(type(cfg), saved)
            cfg.validate()
            require_packages(logger_names(cfg.logger, wandb=cfg.wandb))
            self.dir = RunDirectory(path.parent, path.name, exact_name=True)
        else:
            cfg.validate()  # before anything is written: a rejected config leaves no run directory
            require_packages(logger_names(cfg.logger, wandb=cfg.wandb))  # nor does a missing logger package
            self.dir = RunDirectory(cfg.runs, f"{name}_{cfg.task.slug}")
            self.dir.write_config(dataclasses.replace(cfg))
        self.cfg = cfg
        self.name = name
        #: the run's TorchRL loggers (``loggers.loggers["tensorboard"]`` etc., for what the run does not log itself)
        self.loggers = RunLoggers(
            logger_names(cfg.logger, wandb=cfg.wandb),
            self.path,
            read_json(self.path / "config.json"),
            wandb_mode=cfg.wandb_mode,
        )
        self._figures: dict[str, Path] = {}  # handed out by figure_path: logged as images at close
        self._bar: tqdm | None = None
        self.stage = "setup"  #: the stage running now (the progress bar's name), for error messages
        self.step = 0  #: the last iteration (or step) logged
        self.started = time.perf_counter()
        #: wall seconds per timed part of this process's run (:meth:`timed`; ``collect`` from :meth:`iterations`)
        self.seconds: dict[str, float] = {}
        #: steps the gradient steps' threads down while other processes keep some of the run's cores busy
        #: (the default threads only: an explicit ``train_threads`` is kept, for runs that must be bit-exact)
        self.cores = CoreShare()
        #: per timed part, how many of its blocks ran on each thread count
        self.threads_used: dict[str, dict[int, int]] = {}
        # --threads caps every thread count the library picks while the run lasts, its workers' too
        self._threads_before = os.environ.get(THREADS_ENV)
        if cfg.threads is not None:
            os.environ[THREADS_ENV] = str(cfg.threads)

    def __enter__(self) -> RecipeRun:
        return self

    def __exit__(self, kind, error, traceback) -> None:
        self.close(failed=error is not None)
        if error is not None and hasattr(error, "add_note") and not isinstance(error, KeyboardInterrupt):
            last = self.checkpoints_note()
            error.add_note(f"run {self.path}: stopped in stage '{self.stage}' after step {self.step}; {last}")

    def checkpoints_note(self) -> str:
        """What a user can resume from now."""
        if (self.dir.checkpoints / CHECKPOINT).exists():
            return f"its last checkpoint is kept: --resume {self.path}"
        return f"no population checkpoint yet: --resume {self.path} starts from the last finished stage"

    @property
    def path(self) -> Path:
        return self.dir.path

    # -- checkpoints ---------------------------------------------------------------------------------
    def resume_state(self) -> dict[str, Any] | None:
        """The last checkpoint when resuming, else None.

        Rows of the population's CSVs logged after it are dropped, so curves do not repeat: all of them when
        there is no checkpoint (the population stage then starts again from its beginning).
        """
        if self.cfg.resume is None:
            return None
        state = self.dir.load_checkpoint(CHECKPOINT)
        if state is None and (self.path / "metrics.csv").exists():
            print(
                f"{self.dir.checkpoints / CHECKPOINT} is missing: the population stage starts again from iteration 0"
            )
        self.discard_rows(
            "metrics.csv", "eval.csv", "selections.csv", after=0 if state is None else state["iteration"]
        )
        return state

    def discard_rows(self, *files: str, after: int = 0) -> None:
        """Drop the rows of ``files`` logged after step ``after`` (all of them for 0): a stage that runs again."""
        for file in files:
            truncate_rows(self.path / file, "iteration", after)

    def save(self, state: dict[str, Any]) -> Path:
        """Write the checkpoint (``checkpoints/last.pt``) atomically, with the global RNG states."""
        return self.dir.save_checkpoint({**state, "rng": rng_state()}, CHECKPOINT)

    def save_stage(self, name: str, state: dict[str, Any]) -> Path:
        """Write the result of a stage (e.g. the trained embedding model) as ``checkpoints/<name>.pt``."""
        return self.dir.save_checkpoint(state, f"{name}.pt")

    def load_stage(self, name: str) -> dict[str, Any] | None:
        """A stage saved by :meth:`save_stage` in this run directory, or None."""
        return self.dir.load_checkpoint(f"{name}.pt")

    # -- logging -------------------------------------------------------------------------------------
    def log(self, iteration: int, metrics: dict[str, float], *, file: str = "metrics.csv") -> None:
        """One CSV row (``iteration`` first) and the same scalars at step ``iteration`` in every TorchRL logger."""
        values = {k: float(v) for k, v in metrics.items()}
        self.dir.log({"iteration": iteration, **values}, file=file)
        self.step = iteration
        self.loggers.log(values, step=iteration)

    def write_json(self, name: str, payload: Any) -> Path:
        return self.dir.write_json(name, payload)

    def figure_path(self, name: str) -> Path:
        """Where the figure ``name`` goes (``figures/name``); the loggers that take images get it at :meth:`close`."""
        path = self._figures[name] = self.dir.figure_path(name)
        return path

    def checkpoint(self, iteration: int, *, force: bool = False, **parts: Any) -> Path | None:
        """Save ``parts`` (objects with ``state_dict``) when ``iteration`` is due, or with ``force``."""
        if not (force or iteration % self.cfg.checkpoint_interval == 0 or iteration == self.cfg.iterations):
            return None
        return self.save({"iteration": iteration, **{k: v.state_dict() for k, v in parts.items()}})

    def restore(
        self, state: dict[str, Any] | None, *, initialize: Callable[[], Any] | None = None, **parts: Any
    ) -> int:
        """Load ``parts`` from a checkpoint of :meth:`checkpoint` and the RNG states; returns its iteration.

        Without a checkpoint the population stage starts: ``initialize()`` runs (e.g. the meta controller
        drawing every agent's ``z``) and a checkpoint of iteration 0 is written, so a run killed before its
        first periodic checkpoint resumes exactly; returns 0.
        """
        if state is None:
            if initialize is not None:
                initialize()
            self.checkpoint(0, force=True, **parts)
            return 0
        for name, part in parts.items():
            part.load_state_dict(state[name])
        set_rng_state(state["rng"])
        return int(state["iteration"])

    # -- progress ------------------------------------------------------------------------------------
    def progress(self, start: int, total: int, desc: str) -> tqdm:
        """A progress bar over ``start..total`` (silent with ``cfg.progress=False``); ``desc`` names the stage."""
        self.stage = desc
        self._bar = tqdm(
            total=total, initial=start, desc=desc, disable=not self.cfg.progress, dynamic_ncols=True
        )
        return self._bar

    def set_postfix(self, **values: Any) -> None:
        """Show ``values`` after the current progress bar."""
        if self._bar is not None:
            self._bar.set_postfix(**values)

    def iterations(self, collector, first: int) -> Iterator[tuple[int, Any]]:
        """Yield ``(iteration, batch)`` for iterations ``first + 1 .. cfg.iterations`` with a progress bar.

        The time spent collecting the batches is added to ``seconds["collect"]``.
        """
        bar = self.progress(first, self.cfg.iterations, "population")
        batches = iter(collector)
        for iteration in range(first + 1, self.cfg.iterations + 1):
            with self.timed("collect"):
                batch = next(batches)
            yield iteration, batch
            bar.update(1)
        bar.close()

    @contextmanager
    def timed(self, name: str, *, threads: int | None = None) -> Iterator[None]:
        """Adds the block's wall time to ``seconds[name]``; with ``threads``, runs it on that many torch threads,
        or, unless the config sets ``train_threads``, fewer while other processes keep some of the run's cores
        busy (:class:`~torchrl_htse._cores.CoreShare`); :attr:`threads_used` counts the blocks per thread count.

        Examples:
            >>> import tempfile
            >>> from torchrl_htse.htse import HTSEConfig
            >>> run = RecipeRun(HTSEConfig(runs=tempfile.mkdtemp(), progress=False), "htse")
            >>> with run.timed("update", threads=1):
            ...     pass
            >>> list(run.seconds)
            ['update']
        """
        start = time.perf_counter()
        try:
            if threads is None:
                yield
            else:
                if self.cfg.train_threads is None:
                    threads = self.cores.threads(threads)
                used = self.threads_used.setdefault(name, {})
                used[threads] = used.get(threads, 0) + 1
                with torch_threads(threads):
                    yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    def timings(self) -> dict[str, float]:
        """:attr:`seconds`, with ``total``: this process's time since the run started (a resumed run: since resuming)."""
        return {
            **{k: round(v, 2) for k, v in self.seconds.items()},
            "total": round(time.perf_counter() - self.started, 2),
        }

    def close(self, *, failed: bool = False) -> None:
        """Log the figures written (at the last step logged) and close the loggers (``failed``: the run stopped on
        an error); give the process its thread cap back."""
        if self.cfg.threads is not None:  # the process's own cap again
            if self._threads_before is None:
                os.environ.pop(THREADS_ENV, None)
            else:
                os.environ[THREADS_ENV] = self._threads_before
        if self._bar is not None:
            self._bar.close()
        for path in self._figures.values():
            if path.suffix.lower() in (".png", ".jpg", ".jpeg") and path.exists():
                try:
                    self.loggers.log_figure(path, step=self.step)
                except Exception as error:  # a dashboard's copy is not worth the run's end: the file is kept
                    warnings.warn(
                        f"{path} was not logged to {list(self.loggers.loggers)}: {error!r}", stacklevel=2
                    )
        self._figures.clear()
        self.loggers.close(failed=failed)
