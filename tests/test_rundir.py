"""Tests of the run directory and the figures (torchrl_htse.experiment.RunDirectory, torchrl_htse.plotting)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from torchrl_htse.envs import MAZE_LAYOUT
from torchrl_htse.experiment import RunDirectory, atomic_write_bytes
from torchrl_htse.plotting import plot_trajectories, save_figure


@dataclass
class _Cfg:
    lr: float = 3e-4
    name: str = "x"


def test_config_and_summary_are_json(tmp_path):
    run = RunDirectory(tmp_path, "r")
    run.write_config(_Cfg())
    assert json.loads((run.path / "config.json").read_text()) == {"lr": 3e-4, "name": "x"}
    run.write_json("summary.json", {"t": torch.tensor([1.0, 2.0])})
    assert json.loads((run.path / "summary.json").read_text()) == {"t": [1.0, 2.0]}


def test_two_runs_get_two_directories(tmp_path):
    a, b = RunDirectory(tmp_path, "r"), RunDirectory(tmp_path, "r")
    assert a.path != b.path and a.path.exists() and b.path.exists()


def test_metrics_csv_appends_and_resumes(tmp_path):
    run = RunDirectory(tmp_path, "r", exact_name=True)
    run.log({"step": 1, "loss": 0.5})
    again = RunDirectory(tmp_path, "r", exact_name=True)  # e.g. a resumed run
    again.log({"step": 2, "loss": torch.tensor(0.25)})
    assert (run.path / "metrics.csv").read_text().splitlines() == ["step,loss", "1,0.5", "2,0.25"]
    with pytest.raises(ValueError, match="not in the CSV header"):
        again.log({"step": 3, "other": 1})


def test_checkpoint_round_trip_is_atomic(tmp_path):
    run = RunDirectory(tmp_path, "r")
    assert run.load_checkpoint() is None
    run.save_checkpoint({"w": torch.arange(3), "iteration": 7})
    state = run.load_checkpoint()
    assert state["iteration"] == 7 and state["w"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in run.checkpoints.iterdir()) == ["last.pt", "last.pt.sha256"], (
        "the checkpoint and its hash; no temporary file is left behind"
    )


def test_a_checkpoint_in_a_subfolder_can_be_written_again(tmp_path):
    # a resumed run writes the kept agents of an evaluation it had already reached once
    run = RunDirectory(tmp_path, "r")
    run.save_checkpoint({"iteration": 25}, "agents/000025.pt")
    run.save_checkpoint({"iteration": 25, "again": True}, "agents/000025.pt")
    assert run.load_checkpoint("agents/000025.pt")["again"]
    assert run.load_checkpoint("agents/000025.pt.prev") == {"iteration": 25}


def test_atomic_write_keeps_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = atomic_write_bytes(tmp_path / "f.bin", b"old")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("torchrl_htse.experiment._rundir.os.replace", broken_replace)
    with pytest.raises(OSError):
        atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"old"


def test_trajectory_figure_is_written(tmp_path):
    fig = plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 2) * 2, labels=list("abcd"), title="t")
    out = save_figure(fig, tmp_path / "fig.png")
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"


def test_trajectory_figure_refuses_bad_shapes():
    with pytest.raises(ValueError, match="positions"):
        plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 3))
    with pytest.raises(ValueError, match="labels"):
        plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 2), labels=["a"])


def test_best_trajectories_draws_the_k_best(tmp_path):
    from torchrl_htse.plotting import plot_best_trajectories

    returns = torch.tensor([-5.0, -1.0, -3.0, -2.0])
    fig = plot_best_trajectories(
        MAZE_LAYOUT, torch.rand(4, 10, 2), returns, k=2, lengths=torch.tensor([10, 4, 10, 6])
    )
    lines = fig.axes[0].lines
    assert [line.get_label() for line in lines] == ["agent 1 (-1.0)", "agent 3 (-2.0)"]
    assert [len(line.get_xdata()) for line in lines] == [4, 6]
    save_figure(fig, tmp_path / "best.png")


def test_reward_curves_mark_mutations():
    from torchrl_htse.plotting import plot_reward_curves

    fig = plot_reward_curves(
        torch.arange(0, 100, 10), -torch.rand(10, 4) * 100, mutations=[(50, [1, 3])], signed_log_scale=True
    )
    ax = fig.axes[0]
    assert len(ax.lines) == 1 + 4 + 1, "the median, every agent, the selection"
    crosses = [
        c for c in ax.collections if len(c.get_offsets()) and c.get_offsets().shape[-1] == 2 and c.get_paths()
    ]
    marked = [c for c in crosses if c.get_offsets()[:, 0].tolist() == [50.0, 50.0]]
    assert len(marked) == 1, "a cross on each mutated agent's curve at the selection"
    median = ax.lines[0].get_ydata()  # the median of the agents at each evaluation
    agents = torch.tensor(np.array([line.get_ydata() for line in ax.lines[1:5]]))
    assert torch.allclose(
        torch.as_tensor(median, dtype=torch.float32), agents.quantile(0.5, dim=0).float(), atol=1e-5
    )
    with pytest.raises(ValueError, match="returns"):
        plot_reward_curves(torch.arange(3), torch.rand(4, 2))


def test_json_list_writer_writes_what_json_dumps_does_and_serialises_each_record_once(tmp_path):
    from torchrl_htse.experiment._rundir import JSONListWriter

    calls = []

    def to_dict(record):
        calls.append(record["i"])
        return record

    path = tmp_path / "events.json"
    writer = JSONListWriter(path)
    writer.write([], to_dict)
    assert json.loads(path.read_text()) == []
    events = []
    for i in range(4):
        events.append({"i": i, "kept": [0, i], "nested": {"z": torch.tensor([0.5, i]), "name": "a\nb"}})
        writer.write(events, to_dict)
    expected = [{**e, "nested": {"z": e["nested"]["z"].tolist(), "name": "a\nb"}} for e in events]
    assert path.read_text() == json.dumps(expected, indent=2)
    assert calls == [0, 1, 2, 3], "each record serialised once"
    events[1] = {"i": 9, "kept": [], "nested": {}}  # a record replaced (a resume): written anew
    writer.write(events[:3], to_dict)
    assert [e["i"] for e in json.loads(path.read_text())] == [0, 9, 2] and calls[-2:] == [9, 2]
