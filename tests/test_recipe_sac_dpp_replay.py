"""recipes/sac_dpp_replay.py: SAC with uniform, prioritized and DPP replay runs end to end on a tiny budget."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "sac_dpp_replay.py"
TINY = {
    "iterations": 3,
    "num_envs": 4,
    "frames_per_iteration": 64,
    "init_random_frames": 100,
    "updates_per_iteration": 3,
    "batch_size": 32,
    "hidden": 16,
    "eval_interval": 3,
    "eval_episodes": 2,
    "checkpoint_interval": 3,
    "progress": False,
}


def load_recipe():
    spec = importlib.util.spec_from_file_location("sac_dpp_replay", RECIPE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def read_run(runs: Path) -> tuple[dict, list[dict]]:
    (run,) = runs.iterdir()
    assert (run / "checkpoints" / "last.pt").exists()
    with open(run / "metrics.csv") as file:
        rows = list(csv.DictReader(file))
    return json.loads((run / "summary.json").read_text()), rows


def test_dpp_replay_runs_as_a_script(tmp_path):
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "progress"]
    args = [*flags, "--no-progress", "--replay", "dpp", "--dpp-key", "next.position", "--runs", str(tmp_path)]
    result = subprocess.run(
        [sys.executable, str(RECIPE), *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    summary, rows = read_run(tmp_path)
    assert summary["replay"] == "dpp" and summary["config"]["dpp_key"] == "next.position"
    assert summary["final"]["iteration"] == 3 and 0.0 <= summary["final"]["success_rate"] <= 1.0
    assert summary["frames"] == 3 * 64
    assert math.isnan(float(rows[0]["train/loss_qvalue"])), "no update before init_random_frames"
    assert [float(r["replay/num_greedy"]) for r in rows[1:]] == [32.0, 32.0], "every batch from the greedy"
    coverage = [float(r["replay/coverage"]) for r in rows[1:]]
    assert all(0.01 <= c <= 1.0 for c in coverage), "a share of the 100 cells over POINT's arena"
    assert summary["replay_coverage"] == pytest.approx(sum(coverage) / len(coverage))


@pytest.mark.parametrize("replay", ["uniform", "prioritized"])
def test_uniform_and_prioritized_replay_run(tmp_path, replay):
    recipe = load_recipe()
    summary = recipe.main(recipe.Config(replay=replay, runs=tmp_path, **TINY))
    _, rows = read_run(tmp_path)
    assert summary["replay"] == replay and math.isfinite(summary["final"]["return"])
    assert all(math.isfinite(float(r["train/loss_qvalue"])) for r in rows[1:])
    assert "replay/num_greedy" not in rows[0]


def test_bad_replay_options_are_refused_before_a_run_directory(tmp_path):
    recipe = load_recipe()
    with pytest.raises(ValueError, match="dpp_theta"):
        recipe.main(recipe.Config(replay="dpp", dpp_theta=1.0, runs=tmp_path, **TINY))
    with pytest.raises(ValueError, match="pool_factor"):
        recipe.main(recipe.Config(replay="dpp", dpp_pool_factor=0, runs=tmp_path, **TINY))
    assert not list(tmp_path.iterdir())
