"""RecipeRun: a resume reopens the run and drops the rows after its checkpoint; a rejected config writes
nothing."""

from __future__ import annotations

import pytest
import torch

from torchrl_htse.experiment import PopulationConfig, RecipeRun
from torchrl_htse.htse import HTSEConfig


def test_resume_reopens_the_run_and_drops_rows_after_the_checkpoint(tmp_path):
    run = RecipeRun(PopulationConfig(runs=tmp_path, iterations=7), "r")
    for i in range(1, 6):
        run.log(i, {"train/x": i})
        if i == 3:
            run.save({"iteration": 3, "value": torch.tensor(3.0)})
    again = RecipeRun(PopulationConfig(runs=tmp_path / "elsewhere", iterations=99, resume=run.path), "r")
    assert again.path == run.path and again.cfg.iterations == 7, "the saved config wins"
    state = again.resume_state()
    assert state["iteration"] == 3 and "rng" in state
    rows = (run.path / "metrics.csv").read_text().splitlines()
    assert rows == ["iteration,train/x", "1,1.0", "2,2.0", "3,3.0"]
    with pytest.raises(ValueError, match="resume"):
        RecipeRun(PopulationConfig(resume=tmp_path / "nothing"), "r")


def test_a_rejected_config_leaves_no_run_directory(tmp_path):
    with pytest.raises(ValueError, match="window"):
        RecipeRun(HTSEConfig(window=400, runs=tmp_path), "htse")
    assert not any(tmp_path.iterdir()), "validation comes before anything is written"


def test_resume_drops_selection_rows_after_the_checkpoint(tmp_path):
    run = RecipeRun(PopulationConfig(runs=tmp_path, iterations=5), "r")
    for i in range(1, 5):
        run.log(i, {"select/kept": 1.0}, file="selections.csv")
        if i == 2:
            run.save({"iteration": 2})
    RecipeRun(PopulationConfig(resume=run.path), "r").resume_state()
    assert (run.path / "selections.csv").read_text().splitlines() == [
        "iteration,select/kept",
        "1,1.0",
        "2,1.0",
    ]
