"""benchmarks/end_to_end.py --from-runs: the table of finished runs, with the task's goal and its archive."""

from __future__ import annotations

import importlib.util
import json
import sys

from helpers import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))  # end_to_end imports its siblings
_spec = importlib.util.spec_from_file_location("end_to_end", ROOT / "benchmarks" / "end_to_end.py")
end_to_end = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(end_to_end)

SECONDS = {
    "data": 155.4,
    "embedding": 86.3,
    "collect": 1261.0,
    "update": 132.6,
    "evaluate": 26.3,
    "selection": 0.7,
}


def finished_run(folder, task: str, seed: int, final: dict) -> str:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"seed": seed, "train_threads": None}))
    summary = {"task": task, "seconds": {**SECONDS, "total": 1664.7}, "final": final}
    (folder / "summary.json").write_text(json.dumps(summary))
    return str(folder)


def run_main(monkeypatch, *args: str) -> None:
    monkeypatch.setattr(sys, "argv", ["end_to_end.py", *args])
    end_to_end.main()


def test_from_runs_writes_the_tasks_goal_and_its_archive_scores(tmp_path, monkeypatch):
    final = {"success_rate": None, "routes_successful": None, "median_return": 245.5, "qd_score": 3987.4,
             "coverage": 0.04}  # fmt: skip
    run = finished_run(tmp_path / "run", "ant_omni", 100, final)
    out = tmp_path / "end_to_end_ant_omni.json"
    run_main(monkeypatch, "--env", "ant_omni", "--from-runs", run, "--out", str(out), "--commit", "abc1234")
    payload = json.loads(out.read_text())
    assert (
        payload["goal"] == "a full HTSE run in at most 45 minutes on 2 cores"
        and payload["commit"] == "abc1234"
    )
    (row,) = payload["results"]
    assert row["seed"] == 100 and row["collect_s"] == 1261.0 and abs(row["total_min"] - 1664.7 / 60) < 1e-9
    assert row["qd_score"] == 3987.4 and row["coverage"] == 0.04


def test_from_runs_of_a_task_without_an_archive_or_a_goal_has_neither(tmp_path, monkeypatch):
    final = {"success_rate": 0.5, "routes_successful": 2, "median_return": -138.0}
    run = finished_run(tmp_path / "run", "gym-Pendulum-v1", 0, final)
    out = tmp_path / "end_to_end_pendulum.json"
    run_main(monkeypatch, "--env", "gym:Pendulum-v1", "--from-runs", run, "--out", str(out))
    payload = json.loads(out.read_text())
    (row,) = payload["results"]
    assert "goal" not in payload and "qd_score" not in row and row["success_rate"] == 0.5
