"""A run's TorchRL loggers: the CSV files' scalars, the config and the figures in TensorBoard, MLflow and wandb.

Each backend runs offline on a tiny :class:`RecipeRun` (a few ``log`` calls, one figure) and is read back with
its own reader; a backend whose package is missing is skipped.
"""

from __future__ import annotations

import csv
import json
import math
import struct
from pathlib import Path

import pytest

from torchrl_htse.experiment import PopulationConfig, RecipeRun, _loggers
from torchrl_htse.plotting import save_figure


def tiny_run(tmp_path: Path, **config) -> Path:
    """A run that logs three training rows, two evaluations (one with a NaN) and a selection, and one figure."""
    import matplotlib.pyplot as plt

    cfg = PopulationConfig(runs=tmp_path, progress=False, **config)
    with RecipeRun(cfg, "tiny") as run:
        for i in (1, 2, 3):
            run.log(i, {"train/loss_objective": 1.0 / i, "train/lr": 3e-4})
        run.log(2, {"eval/median_return": -3.5, "post/median_return": math.nan}, file="eval.csv")
        run.log(3, {"eval/median_return": -1.25, "post/median_return": -2.0}, file="eval.csv")
        run.log(3, {"select/kept": 5, "select/mutated": 5}, file="selections.csv")
        figure, axes = plt.subplots(figsize=(2, 2))
        axes.plot([0, 1], [1, 0])
        save_figure(figure, run.figure_path("timeline.png"))
    return run.path


def resume_run(path: Path) -> None:
    """Resume ``path`` and log one more training row (step 4)."""
    with RecipeRun(PopulationConfig(resume=path, progress=False), "tiny") as run:
        run.log(4, {"train/loss_objective": 0.25, "train/lr": 3e-4})


def csv_scalars(path: Path) -> dict[str, dict[int, float]]:
    """Every scalar of the run's CSV files: name -> step -> value."""
    out: dict[str, dict[int, float]] = {}
    for file in ("metrics.csv", "eval.csv", "selections.csv"):
        with open(path / file, newline="") as f:
            for row in csv.DictReader(f):
                step = int(row.pop("iteration"))
                for name, value in row.items():
                    out.setdefault(name, {})[step] = float(value)
    return out


def assert_same(logged: dict[str, dict[int, float]], expected: dict[str, dict[int, float]]) -> None:
    assert set(logged) == set(expected), "the same metric names as the CSV columns"
    for name, values in expected.items():
        assert set(logged[name]) == set(values), name
        for step, value in values.items():
            got = logged[name][step]
            assert (math.isnan(got) and math.isnan(value)) or got == pytest.approx(value, rel=1e-6), (
                name,
                step,
            )


def test_bad_logger_fails_before_a_run_directory(tmp_path):
    with pytest.raises(
        ValueError, match=r"logger must be one or more of csv, tensorboard, wandb, mlflow.*'tb'"
    ):
        RecipeRun(PopulationConfig(runs=tmp_path, progress=False, logger=("csv", "tb")), "tiny")
    assert not any(tmp_path.iterdir())


def test_missing_package_says_what_to_install(tmp_path, monkeypatch):
    real = _loggers.importlib.util.find_spec
    monkeypatch.setattr(
        _loggers.importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else real(name, *a)
    )
    with pytest.raises(
        ModuleNotFoundError, match=r"--logger mlflow needs the 'mlflow' package.*pip install mlflow"
    ):
        RecipeRun(PopulationConfig(runs=tmp_path, progress=False, logger=("tensorboard", "mlflow")), "tiny")
    assert not any(tmp_path.iterdir())


def test_csv_alone_writes_only_the_run_directory(tmp_path):
    path = tiny_run(tmp_path)
    assert not {"tensorboard", "wandb", "mlflow", _loggers.STATE} & {p.name for p in path.iterdir()}
    assert csv_scalars(path)["select/kept"] == {3: 5.0}


def test_tensorboard_holds_the_csv_scalars_config_and_figures(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams.plugin_data_pb2 import HParamsPluginData

    path = tiny_run(tmp_path, logger=("csv", "tensorboard"))
    resume_run(path)
    board = path / "tensorboard"
    events = EventAccumulator(str(board), size_guidance={"scalars": 0, "images": 0})
    events.Reload()
    scalars = {tag: {e.step: e.value for e in events.Scalars(tag)} for tag in events.Tags()["scalars"]}
    assert_same(scalars, csv_scalars(path))
    assert scalars["train/loss_objective"][4] == pytest.approx(0.25), (
        "the resumed run logs to the same folder"
    )
    assert [(image.step, image.width > 0) for image in events.Images("figures/timeline")] == [(3, True)]
    # the config as hyperparameters, once (TensorBoard's own sub-folder; the resumed run does not add one)
    (hparams_dir,) = [p for p in board.iterdir() if p.is_dir()]
    hparams = EventAccumulator(str(hparams_dir))
    hparams.Reload()
    content = hparams.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    session = HParamsPluginData.FromString(content).session_start_info
    assert session.hparams["num_agents"].number_value == 10
    assert session.hparams["logger"].string_value == '["csv", "tensorboard"]'


def test_mlflow_run_holds_the_csv_scalars_config_and_figures_and_resumes(tmp_path, monkeypatch):
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # the run's own store
    path = tiny_run(tmp_path, logger=("mlflow",))
    run_id = json.loads((path / _loggers.STATE).read_text())["mlflow"]["run_id"]
    resume_run(path)
    client = MlflowClient(f"sqlite:///{path / 'mlflow' / 'mlflow.db'}")
    run = client.get_run(run_id)
    assert run.info.run_name == path.name and run.info.status == "FINISHED"
    (experiment,) = [e for e in client.search_experiments() if e.name == _loggers.PROJECT]
    assert [r.info.run_id for r in client.search_runs([experiment.experiment_id])] == [run_id], (
        "the resumed run reopens its MLflow run"
    )
    logged = {
        name: {m.step: m.value for m in client.get_metric_history(run_id, name)} for name in run.data.metrics
    }
    assert_same(logged, csv_scalars(path))
    assert run.data.params["seed"] == "0" and run.data.params["logger"] == '["mlflow"]'
    assert [a.path for a in client.list_artifacts(run_id, "figures")] == ["figures/timeline.png"]


def wandb_records(path: Path) -> list:
    """The records of an offline wandb run file (LevelDB log blocks of protobuf records)."""
    from wandb.proto import wandb_internal_pb2

    data, records, chunk, pos, block = path.read_bytes(), [], b"", 7, 32768  # 7: the ':W&B' file header
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a record header is padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        chunk += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # a full record, or the last part of one
            record = wandb_internal_pb2.Record()
            record.ParseFromString(chunk)
            records.append(record)
            chunk = b""
    return records


def test_wandb_offline_run_holds_the_csv_scalars_config_and_figures(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    import wandb

    path = tiny_run(tmp_path, wandb=True)  # --wandb: the same as --logger wandb
    wandb.teardown()  # wandb's service process writes the offline file: wait for it
    (run_file,) = (path / "wandb").glob("offline-run-*/run-*.wandb")
    records = wandb_records(run_file)
    history = [
        {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item}
        for r in records
        if r.WhichOneof("record_type") == "history"
    ]
    logged: dict[str, dict[int, float]] = {}
    for row in history:
        for name, value in row.items():
            prefix = name.split("/")[0]
            if prefix in ("train", "eval", "post", "select") and not name.endswith("/step"):
                logged.setdefault(name, {})[row[f"{prefix}/step"]] = float(value)
    assert_same(logged, csv_scalars(path))
    config = {
        u.key: json.loads(u.value_json) for r in records if r.HasField("config") for u in r.config.update
    }
    assert config["env"] == "point" and config["wandb"] is True
    assert any(row.get("figures/timeline/_type") == "image-file" for row in history)
