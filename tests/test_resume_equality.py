"""A run killed after a checkpoint and resumed ends with the numbers of the same run left unbroken (CPU)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from helpers import load_recipe

from torchrl_htse.experiment import RecipeRun


class _Killed(RuntimeError):
    pass


def _tiny(recipe, runs: Path):
    # 30 steps per iteration against episodes of 200: every checkpoint falls mid-episode; selections
    # at 2, 4 and 6, so the run killed at 4 selects again after resuming
    return recipe.Config(
        data_frames=3200, data_envs=16, embedding_steps=10, embedding_hidden=16, num_agents=4, num_keep=2,
        envs_per_agent=2, steps_per_iteration=30, iterations=8, selection_interval=2, final_iterations=0,
        eval_interval=2, checkpoint_interval=2, runs=runs, progress=False,
    )  # fmt: skip


def _final(run_dir: Path) -> tuple[dict, list[str]]:
    summary = json.loads((run_dir / "summary.json").read_text())
    metrics = (run_dir / "metrics.csv").read_text().splitlines()
    return summary, metrics


@pytest.mark.parametrize("name", ["htse_point", "dvd_ppo"])
def test_killed_and_resumed_run_ends_like_an_unbroken_one(tmp_path, monkeypatch, name):
    recipe = load_recipe(name)
    if name == "dvd_ppo":
        cfg = recipe.Config(
            num_agents=3, envs_per_agent=2, steps_per_iteration=30, iterations=6, eval_interval=2,
            checkpoint_interval=2, runs=tmp_path / "unbroken", progress=False,
        )  # fmt: skip
    else:
        cfg = _tiny(recipe, tmp_path / "unbroken")
    unbroken = recipe.main(cfg)

    checkpoint = RecipeRun.checkpoint

    def checkpoint_then_die(self, iteration, **kwargs):
        path = checkpoint(self, iteration, **kwargs)
        if iteration == 4:
            raise _Killed(f"killed after the checkpoint of iteration {iteration}")
        return path

    monkeypatch.setattr(RecipeRun, "checkpoint", checkpoint_then_die)
    broken_cfg = type(cfg)(**{**cfg.__dict__, "runs": tmp_path / "broken"})
    with pytest.raises(_Killed):
        recipe.main(broken_cfg)
    monkeypatch.setattr(RecipeRun, "checkpoint", checkpoint)
    (run_dir,) = (tmp_path / "broken").iterdir()
    torch.manual_seed(12345)  # a fresh process would not share this one's RNG state: resume must restore it
    resumed = recipe.main(type(cfg)(resume=run_dir, progress=False))

    assert resumed["final_returns"] == unbroken["final_returns"]
    assert resumed["final"] == unbroken["final"]
    (unbroken_dir,) = (tmp_path / "unbroken").iterdir()
    metrics = (run_dir / "metrics.csv").read_text().splitlines()
    reference = (unbroken_dir / "metrics.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in metrics] == [row.split(",")[0] for row in reference]
    # everything but the wall-clock columns agrees row for row
    header = reference[0].split(",")
    timed = {i for i, column in enumerate(header) if "time" in column or "fps" in column}
    strip = lambda rows: [[v for i, v in enumerate(r.split(",")) if i not in timed] for r in rows]  # noqa: E731
    assert strip(metrics) == strip(reference)
