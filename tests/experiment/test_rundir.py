"""RunDirectory: config and summary as JSON, distinct directories, the metrics CSV, atomic checkpoints and
writes, the JSON list writer."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest
import torch

from torchrl_htse.experiment import RunDirectory, atomic_write_bytes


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
