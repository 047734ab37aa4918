"""benchmarks/equal_tuning.py: each method's sweep table and the choice of every method, from finished runs.

The specs, the budget and the pick are tested in ``tests/comparison/test_tuning.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from helpers import ROOT


def _finished(folder: Path, cell: str, seed: int, success: float, qd: float) -> None:
    run = folder / "runs" / cell / f"seed{seed}" / "run-1"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"seed": seed}))
    final = {"success_rate": success, "median_return": -1.0, "qd_score": qd}
    (run / "summary.json").write_text(json.dumps({"final": final, "commit": "abc1234"}))


def test_table_only_writes_each_methods_sweep_and_the_choice_of_every_method(tmp_path):
    for seed, (a, b) in zip((100, 101), [(0.2, 0.4), (0.2, 0.0)]):  # DvD-PPO: 0.2 both, QD-score decides
        _finished(tmp_path / "dvd_maze", "gae_lambda=0.95", seed, a, 10.0)
        _finished(tmp_path / "dvd_maze", "gae_lambda=1.0", seed, b, 20.0)
    _finished(tmp_path / "qd_maze", "gae_lambda=0.95", 100, 0.5, 1.0)
    _finished(tmp_path / "qd_maze", "gae_lambda=1.0", 100, 0.1, 99.0)
    for cell, qd in (
        ("iso_sigma=0.005", 5.0),
        ("iso_sigma=0.02", 7.0),
    ):  # MAP-Elites: its archive, no success
        run = tmp_path / "me_maze" / "runs" / cell / "seed100" / "run-1"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({"final": {"qd_score": qd}, "commit": "abc1234"}))
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "equal_tuning.py"), "--env", "maze", "--table-only",
         "--out-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=300, check=False, cwd=ROOT,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    payload = json.loads((tmp_path / "choice.json").read_text())
    assert list(payload["results"]) == ["DvD-PPO", "QD-PPO", "MAP-Elites"], "a method with no run is left out"
    assert payload["results"]["DvD-PPO"]["picked"] == "gae_lambda=1.0"
    assert payload["results"]["MAP-Elites"]["picked"] == "iso_sigma=0.02", "no success rate: the QD-score"
    assert payload["results"]["QD-PPO"]["picked"] == "gae_lambda=0.95"
    assert (
        payload["commit"] == "abc1234"
        and payload["rule"] == "success_rate, then qd_score, then median_return"
    )
    table = (tmp_path / "choice.md").read_text()
    assert "| DvD-PPO | gae_lambda=1.0 | 100, 101 | 0.20 ± 0.28 | 20 ± 0 | -1.0 ± 0.0 | yes |" in table
    assert (
        (tmp_path / "dvd_maze" / "sweep.md").read_text().startswith("| gae_lambda | seeds | success_rate |")
    )
    sweep_payload = json.loads((tmp_path / "dvd_maze" / "sweep.json").read_text())
    assert sweep_payload["commit"] == "abc1234", "a sweep table names the commit of its runs, not its own"

    empty = tmp_path / "nothing"
    empty.mkdir()
    none = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "equal_tuning.py"), "--env", "maze", "--table-only",
         "--out-dir", str(empty)],
        capture_output=True, text=True, timeout=300, check=False, cwd=ROOT,
    )  # fmt: skip
    assert none.returncode != 0 and "no finished run under" in none.stderr
