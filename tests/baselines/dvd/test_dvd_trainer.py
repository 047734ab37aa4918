"""DvD-PPO's trainer pieces: DvDConfig, make_dvd_population and the lambda schedule."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from helpers import SMALL_POPULATION

from torchrl_htse.baselines.dvd import DvDConfig, DvDLambda, make_dvd_population
from torchrl_htse.experiment import RecipeRun, config_from_dict


@pytest.mark.parametrize(
    ("field", "value"), [("dvd_lambda", -0.1), ("lambda_arms", (0.5,)), ("dvd_states", 1)]
)
def test_dvd_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        DvDConfig(**{field: value}).validate()


def test_dvd_config_round_trips_through_json(tmp_path):
    cfg = DvDConfig(adaptive_lambda=True, lambda_arms=(0.0, 0.1, 0.5), runs=tmp_path)
    saved = json.loads((RecipeRun(cfg, "d").path / "config.json").read_text())
    assert config_from_dict(DvDConfig, saved) == cfg


def test_dvd_population_adds_the_weighted_log_det_to_the_update():
    torch.manual_seed(0)
    population, dvd = make_dvd_population(DvDConfig(**SMALL_POPULATION, dvd_states=8))
    assert population.ppo.extra_loss is dvd and dvd.coef == 0.01 and dvd.num_states == 8
    batch = next(iter(population.collector))
    stats = population.ppo.update(batch.clone())
    assert torch.isfinite(stats["log_det"]).all() and (stats["kernel_mean"] < 1).all()
    torch.testing.assert_close(stats["loss_diversity"], -0.01 * stats["log_det"])
    dvd.coef = 0.0  # what the bandit's arm 0 does: the term is off
    stats = population.ppo.update(batch.clone())
    assert (stats["loss_diversity"] == 0).all()
    population.collector.shutdown()


def test_dvd_lambda_fixed_never_evaluates():
    schedule = DvDLambda(DvDConfig(dvd_lambda=0.1), eval_seed=1)
    assert [schedule.sample() for _ in range(3)] == [0.1] * 3
    schedule.update(collector=None)  # no bandit: nothing is evaluated
    assert schedule.arm_counts() == {}


def test_dvd_lambda_bandit_learns_from_the_best_return_and_resumes():
    cfg = DvDConfig(adaptive_lambda=True)
    schedule = DvDLambda(cfg, eval_seed=1)
    for best in [1.0, 3.0, 2.0]:
        assert schedule.sample() in (0.0, 0.5)
        schedule.update(None, SimpleNamespace(returns=torch.tensor([best - 5.0, best, best - 1.0])))
    assert [score for _, score, _ in schedule.bandit.history] == [1.0, 3.0, 2.0]
    assert sum(schedule.arm_counts().values()) == 3
    again = DvDLambda(cfg, eval_seed=1)
    again.load_state_dict(schedule.state_dict())
    assert [again.sample() for _ in range(10)] == [schedule.sample() for _ in range(10)]
