"""A run's TorchRL loggers (``torchrl.record.loggers``): every row the run logs, fanned out to the chosen backends.

The run directory's own CSV files (``metrics.csv``, ``eval.csv``, ...) are always written (:class:`RunDirectory`);
they are the ``csv`` backend, whose figures are the PNG files of ``figures/`` (TorchRL's ``CSVLogger`` takes no
images, and its one-file-per-scalar layout would only copy those CSVs). The others are TorchRL's logger classes, so a run feeds the dashboards TorchRL users
already have, under the CSV columns' names (``eval/median_return``, ``train/loss_objective``, ...):

* ``tensorboard``: :class:`~torchrl.record.loggers.TensorboardLogger` writing ``<run dir>/tensorboard/``;
  the config through ``log_hparams`` (TensorBoard keeps it in a sub-folder of its own), the figures with
  ``SummaryWriter.add_image``. A resumed run appends to the same folder: the iterations between the checkpoint
  it resumes from and the interruption then show twice (the killed process's points are kept).
* ``wandb``: :class:`~torchrl.record.loggers.WandbLogger`, project ``torchrl_htse``, the run directory's name as
  name and id (a resumed run continues that id), files under ``<run dir>/wandb/``, mode ``wandb_mode`` (offline
  by default); each prefix (``eval/``, ``train/``, ...) gets its own step key (``eval/step``), TorchRL's way;
  the figures as ``wandb.Image``.
* ``mlflow``: :class:`~torchrl.record.loggers.MLFlowLogger`, experiment ``torchrl_htse``, run named after the run
  directory, in the store ``MLFLOW_TRACKING_URI`` names or else a SQLite store of the run's own
  (``<run dir>/mlflow/mlflow.db``, artifacts beside it: MLflow 3 refuses plain ``file:`` stores); a resumed run
  reopens its MLflow run (its id is kept in ``loggers.json``); the figures as artifacts (``mlflow.log_artifact``).

The figures go out once, when the run closes, at the last step it logged. Videos and histograms are not logged
by the runs; ``RunLoggers.loggers`` hands out the TorchRL loggers for that.
"""

from __future__ import annotations

import importlib.util
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl.record.loggers import Logger, MLFlowLogger, TensorboardLogger, WandbLogger

from ._rundir import atomic_write_bytes, read_json

#: the backends ``--logger`` takes; ``csv`` is the run directory's own files, always written
LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
#: the pip package each backend needs (all of them: ``pip install "torchrl-htse[loggers]"``)
PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
PROJECT = "torchrl_htse"  #: the wandb project and MLflow experiment every run logs to
STATE = "loggers.json"  #: in the run directory: what a resumed run needs to reopen its loggers' runs


def logger_names(value: str | Sequence[str], *, wandb: bool = False) -> tuple[str, ...]:
    """The backends ``value`` names (one name or several), each once, in order; ``wandb`` adds wandb (``--wandb``).

    Raises:
        ValueError: naming ``logger`` and the allowed values, for anything else.

    Examples:
        >>> logger_names(["csv", "tensorboard", "csv"], wandb=True)
        ('csv', 'tensorboard', 'wandb')
        >>> logger_names("tb")
        Traceback (most recent call last):
        ...
        ValueError: logger must be one or more of csv, tensorboard, wandb, mlflow (e.g. --logger csv tensorboard), got 'tb'
    """
    names = [value] if isinstance(value, str) else value
    if not isinstance(names, list | tuple) or not all(n in LOGGERS for n in names):
        raise ValueError(
            f"logger must be one or more of {', '.join(LOGGERS)} (e.g. --logger csv tensorboard), got {value!r}"
        )
    return tuple(dict.fromkeys([*names, *(["wandb"] if wandb else [])]))


def require_packages(names: Iterable[str]) -> None:
    """Raise ``ModuleNotFoundError`` saying which pip package to install for the first backend that lacks its own."""
    for name in names:
        package = PACKAGES.get(name)
        if package is not None and importlib.util.find_spec(package) is None:
            raise ModuleNotFoundError(
                f"--logger {name} needs the {package!r} package, which is not installed: pip install {package} "
                f'(or pip install "torchrl-htse[loggers]" for every backend)',
                name=package,
            )


def hparams(config: Mapping[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """``config`` flattened (``a/b``) to the values every backend takes: numbers, strings and bools; others as JSON.

    Examples:
        >>> hparams({"seed": 0, "resume": None, "logger": ["csv"], "gym": {"a": 1}})
        {'seed': 0, 'resume': 'null', 'logger': '["csv"]', 'gym/a': 1}
    """
    out: dict[str, bool | int | float | str] = {}
    for key, value in config.items():
        if isinstance(value, Mapping) and value:
            out.update(hparams(value, f"{prefix}{key}/"))
        elif isinstance(value, bool | int | float | str):
            out[f"{prefix}{key}"] = value
        else:
            out[f"{prefix}{key}"] = json.dumps(value)
    return out


class _MLflowRun(MLFlowLogger):
    """TorchRL's MLFlowLogger with a run name, reopening the run ``run_id`` where given; its run ends on close.

    TorchRL's own always starts a new, unnamed run, never ends it, and its ``log_hparams`` needs omegaconf.
    MLflow's ``set_tracking_uri`` also sets ``MLFLOW_TRACKING_URI`` for the whole process: close sets it back.
    """

    def __init__(
        self, tracking_uri: str, *, run_name: str, run_id: str | None, artifact_location: str | None
    ) -> None:
        self.run_name, self.run_id, self.resumed = run_name, run_id, False
        self._uri_before = os.environ.get("MLFLOW_TRACKING_URI")
        super().__init__(PROJECT, tracking_uri, artifact_location=artifact_location)

    def _create_experiment(self):
        import mlflow
        from mlflow.exceptions import MlflowException

        if self.run_id is not None:
            try:
                run = mlflow.start_run(run_id=self.run_id)
            except MlflowException as error:  # deleted, or another store: a new run rather than no run
                print(f"MLflow run {self.run_id} cannot be reopened ({error}); logging to a new run")
            else:
                self.id, self.resumed = run.info.experiment_id, True
                return run
        experiment = mlflow.get_experiment_by_name(PROJECT)
        self.id = (
            mlflow.create_experiment(**self._mlflow_kwargs)
            if experiment is None
            else experiment.experiment_id
        )
        run = mlflow.start_run(experiment_id=self.id, run_name=self.run_name)
        self.run_id = run.info.run_id
        return run

    def log_hparams(self, cfg: Mapping[str, Any]) -> None:
        import mlflow

        mlflow.log_params(dict(cfg), run_id=self.run_id)

    def shutdown(self, timeout: float | None = None, *, status: str = "FINISHED") -> None:
        import mlflow

        if not self._service_shutdown:
            mlflow.end_run(status=status)
            mlflow.set_tracking_uri(self._uri_before)
        super().shutdown(timeout)


class RunLoggers:
    """Fans the rows of one run out to TorchRL loggers: one job, called by :class:`RecipeRun`.

    Args:
        names: the backends (from :func:`logger_names`); ``csv`` adds none (the run directory writes its CSVs).
        path: the run directory.
        config: the run's config as saved (``config.json``), logged with ``log_hparams`` where the backend's run
            is new.

    Keyword Args:
        wandb_mode: ``offline``, ``online`` or ``disabled``.

    Examples:
        >>> import tempfile
        >>> loggers = RunLoggers(("csv",), Path(tempfile.mkdtemp()), {"seed": 0})
        >>> loggers.log({"eval/median_return": -3.5}, step=1)  # csv only: nothing beyond the run's own CSVs
        >>> loggers.loggers
        {}
    """

    def __init__(
        self, names: Sequence[str], path: Path, config: Mapping[str, Any], *, wandb_mode: str = "offline"
    ) -> None:
        require_packages(names)
        self.path = Path(path)
        #: the TorchRL logger of each backend other than csv, by name
        self.loggers: dict[str, Logger] = {}
        state_path = self.path / STATE
        self._state: dict[str, Any] = read_json(state_path) if state_path.exists() else {}
        flat = hparams(config)
        try:
            if "tensorboard" in names:
                fresh = not (self.path / "tensorboard").exists()
                self.loggers["tensorboard"] = TensorboardLogger(
                    exp_name="tensorboard", log_dir=str(self.path)
                )
                if fresh:
                    self.loggers["tensorboard"].log_hparams(flat)
            if "wandb" in names:
                os.environ.setdefault("WANDB_SILENT", "true")
                self.loggers["wandb"] = WandbLogger(
                    exp_name=self.path.name,
                    save_dir=str(self.path),
                    id=self.path.name.replace(".", "-"),
                    project=PROJECT,
                    mode=wandb_mode,
                    log_env_packages=False,  # its config key "env" would clash with the config's own (the task)
                )
                self.loggers["wandb"].log_hparams(dict(config))
            if "mlflow" in names:
                self.loggers["mlflow"] = self._mlflow(flat)
        except BaseException:
            self.close()
            raise

    def _mlflow(self, flat: dict[str, Any]) -> _MLflowRun:
        """The run's MLflow logger: its own SQLite store unless ``MLFLOW_TRACKING_URI`` names one."""
        uri = os.environ.get("MLFLOW_TRACKING_URI") or None
        saved = self._state.get("mlflow", {})
        run_id = saved.get("run_id") if saved.get("tracking_uri") == uri else None
        artifacts = None
        if uri is None:
            folder = self.path / "mlflow"
            folder.mkdir(exist_ok=True)
            uri_used = f"sqlite:///{(folder / 'mlflow.db').resolve()}"
            artifacts = (folder / "artifacts").resolve().as_uri()
        else:
            uri_used = uri
        logger = _MLflowRun(uri_used, run_name=self.path.name, run_id=run_id, artifact_location=artifacts)
        if not logger.resumed:
            logger.log_hparams(flat)
            self._state["mlflow"] = {"tracking_uri": uri, "run_id": logger.run_id}
            atomic_write_bytes(self.path / STATE, json.dumps(self._state, indent=2).encode())
        return logger

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """The scalars ``metrics`` at ``step`` in every backend, under the same names."""
        for logger in self.loggers.values():
            logger.log_metrics(dict(metrics), step=step)

    def log_figure(self, path: Path, step: int) -> None:
        """The image file ``path`` as ``figures/<stem>``: TensorBoard ``add_image``, ``wandb.Image``, an MLflow artifact."""
        tag = f"figures/{Path(path).stem}"
        if "tensorboard" in self.loggers:
            import numpy as np
            from PIL import Image

            with Image.open(path) as image:
                pixels = np.asarray(image.convert("RGB"))
            self.loggers["tensorboard"].experiment.add_image(tag, pixels, global_step=step, dataformats="HWC")
        if "wandb" in self.loggers:
            import wandb

            self.loggers["wandb"].experiment.log({tag: wandb.Image(str(path))})
        if "mlflow" in self.loggers:
            import mlflow

            mlflow.log_artifact(str(path), artifact_path="figures", run_id=self.loggers["mlflow"].run_id)

    def close(self, *, failed: bool = False) -> None:
        """Flush and close every logger (an MLflow run ends ``FAILED`` with ``failed``); safe to call twice."""
        while self.loggers:
            _, logger = self.loggers.popitem()
            if isinstance(logger, _MLflowRun):
                logger.shutdown(status="FAILED" if failed else "FINISHED")
            else:
                logger.close()
