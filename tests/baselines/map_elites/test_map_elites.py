"""MAP-Elites from pyribs: policies in and out of flat vectors, graded like every method, resumed exactly."""

from __future__ import annotations

import csv
import json
import pickle

import numpy as np
import pytest
import torch
from helpers import load_recipe

from torchrl_htse.baselines.map_elites import MapElitesConfig, PolicyEvaluator, final_behaviour
from torchrl_htse.experiment import PopulationConfig


@pytest.fixture(scope="module")
def evaluator():
    evaluator = PolicyEvaluator(PopulationConfig(env="point"), batch=4, seed=0)
    yield evaluator
    evaluator.close()


def test_a_vector_is_the_network_and_evaluates_as_one(evaluator):
    solutions = evaluator.fresh_solutions(4, torch.Generator().manual_seed(1))
    assert not torch.equal(solutions[0], solutions[1]), "each network draws its own weights"
    first = evaluator.evaluate(solutions, seed=3)
    params = evaluator.population.params.data
    flat = torch.cat([leaf.reshape(4, -1) for _, leaf in evaluator._leaves], -1)
    assert torch.equal(flat.double(), solutions.float().double()) and params.batch_size == (4,)
    again = evaluator.evaluate(solutions.numpy(), seed=3)
    assert torch.equal(first.returns, again.returns), "deterministic policies, same start: same episodes"
    assert final_behaviour(first).shape == (4, 2)


def test_bad_solutions_and_configs_are_refused(evaluator):
    with pytest.raises(ValueError, match="solutions must have shape"):
        evaluator.load(torch.zeros(3, evaluator.solution_dim))
    with pytest.raises(ValueError, match="solutions must be finite"):
        evaluator.load(torch.full((4, evaluator.solution_dim), float("nan")))
    with pytest.raises(ValueError, match="emitter must be one of"):
        MapElitesConfig(env="point", emitter="cma").validate()
    with pytest.raises(ValueError, match="descriptor box"):
        MapElitesConfig(env="gym:Pendulum-v1", position_key="observation").validate()


def _rows(run) -> list[dict]:
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_the_recipe_fills_the_archive_within_its_frames_and_resumes_exactly(tmp_path):
    recipe = load_recipe("map_elites")
    settings = dict(
        env="point", solutions_per_generation=8, archive_cells=10, checkpoint_interval=1, progress=False
    )
    whole = recipe.main(recipe.Config(frames=8 * 200 * 4, runs=tmp_path / "whole", **settings))
    (run,) = (tmp_path / "whole").iterdir()
    rows = _rows(run)
    assert whole["generations"] == len(rows) and float(rows[-1]["frames"]) >= 8 * 200 * 4 > float(
        rows[-2]["frames"]
    )
    archive = pickle.loads((run / "archive.pkl").read_bytes())
    assert len(archive) == round(float(rows[-1]["archive/coverage"]) * 100) == whole["final"]["archive_size"]
    assert (run / "figures" / "archive.png").exists() and (run / "checkpoints" / "last.pt").exists()

    # the same run stopped after 2 generations, then resumed with the whole budget
    recipe.main(recipe.Config(frames=8 * 200 * 2 - 1, runs=tmp_path / "part", **settings))
    (part,) = (tmp_path / "part").iterdir()
    config = json.loads((part / "config.json").read_text())
    config["frames"] = 8 * 200 * 4
    (part / "config.json").write_text(json.dumps(config))
    resumed = recipe.main(recipe.Config(resume=part, progress=False))
    assert resumed["generations"] == whole["generations"]
    assert resumed["final"] == whole["final"], (
        "the emitter's and the archive's state came back with the scheduler"
    )
    assert [r["archive/qd_score"] for r in _rows(part)] == [r["archive/qd_score"] for r in rows]
    assert np.isfinite(whole["final"]["qd_score"])


def test_a_task_sets_map_elites_own_defaults_over_every_methods():
    from dataclasses import replace

    from torchrl_htse.tasks import POINT

    task = replace(
        POINT,
        name="point_me_defaults",
        defaults={"population": {"iterations": 7}, "map_elites": {"iso_sigma": 0.02}},
    )
    cfg = MapElitesConfig.for_task(task)
    assert (cfg.iso_sigma, cfg.iterations) == (0.02, 7), "its own entry over the population's"
    assert MapElitesConfig.for_task(task, iso_sigma=0.01).iso_sigma == 0.01, "a flag over the task's default"
    assert PopulationConfig.for_task(task).iterations == 7
    with pytest.raises(ValueError, match="does not have"):
        MapElitesConfig.for_task(replace(task, defaults={"map_elites": {"gae": 1.0}}))
