"""PopulationConfig and parse_config: thread counts, the JSON round trip, a task's defaults under the flags."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_htse.experiment import PopulationConfig, RecipeRun, config_from_dict
from torchrl_htse.htse import HTSEConfig


def test_gradient_steps_get_their_own_thread_count_and_collection_keeps_one(monkeypatch):
    from torchrl_htse.experiment import _config, torch_threads

    monkeypatch.setattr(_config, "usable_cores", lambda: 16)
    assert HTSEConfig().training_threads() == 4  # small networks: at most 4 by default
    assert HTSEConfig(train_threads=6).training_threads() == 6
    assert HTSEConfig(collector_workers=2).training_threads() == 1  # workers collect beside the update
    monkeypatch.setattr(_config, "usable_cores", lambda: 1)
    assert HTSEConfig().training_threads() == 1
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError, match="inside"):
        with torch_threads(2):
            assert torch.get_num_threads() == 2
            raise RuntimeError("inside")
    assert torch.get_num_threads() == before  # restored after an error too
    with pytest.raises(ValueError, match="threads must be a positive int"):
        with torch_threads(0):
            pass


def test_config_round_trips_through_json(tmp_path):
    cfg = HTSEConfig(num_agents=6, num_keep=3, runs=tmp_path)
    run = RecipeRun(cfg, "x")
    saved = json.loads((run.path / "config.json").read_text())
    assert config_from_dict(HTSEConfig, saved) == cfg
    with pytest.raises(ValueError, match="does not know"):
        config_from_dict(PopulationConfig, saved)


def test_task_defaults_come_under_the_flags():
    from torchrl_htse.experiment import parse_config

    point = HTSEConfig.for_task("point")
    assert (point.gae_lambda, point.final_iterations, point.steps_per_iteration) == (1.0, None, 100)
    maze = parse_config(HTSEConfig, ["--env", "maze", "--gae-lambda", "0.9"])
    assert maze.selection_interval == 100 and maze.gae_lambda == 0.9, "the flag wins over the task's default"
    # every method gets the task's population budget, the one the comparisons run at
    for cls in (PopulationConfig, HTSEConfig):
        for task in ("point", "maze"):
            cfg = cls.for_task(task)
            budget = (cfg.steps_per_iteration, cfg.iterations, cfg.eval_interval, cfg.checkpoint_interval)
            assert budget == (100, 700 if task == "point" else 1200, 25, 25), (cls.__name__, task)
    assert PopulationConfig.for_task("point").gae_lambda == PopulationConfig().gae_lambda
    with pytest.raises(SystemExit, match="env must be a registered task"):
        parse_config(HTSEConfig, ["--env", "moon"])
