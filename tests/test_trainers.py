"""Tests of the experiment plumbing: configs and task defaults, evaluation grading, run directories with resume."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_htse.envs import PointEnv, waypoint_rollout
from torchrl_htse.experiment import (
    PopulationConfig,
    RecipeRun,
    config_from_dict,
    grade_rollout,
    make_population,
)
from torchrl_htse.htse import HTSEConfig, make_meta_controller
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.tasks import POINT


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("env", "moon"),
        ("num_agents", 1),
        ("iterations", 0),
        ("lr", 0.0),
        ("gamma", 1.5),
        ("gae_lambda", 1.01),
        ("wandb_mode", "cloud"),
        ("theta", 1.0),
        ("num_keep", 10),
        ("embedding_batch", 2),
        ("window", 0),
        ("final_iterations", -1),
        ("final_iterations", 300),
        ("final_iterations", 2.5),
        ("final_recall", True),  # without elitist selection there is nothing to recall
        ("lr", float("inf")),
        ("exploration_scale", 0.0),
        ("window", 200),  # POINT's episodes are 200 steps
        ("max_steps", 10),  # a gym:<id> option on a registered task
        ("gym_kwargs", '{"a": 1}'),
        ("seed", -1),
        ("train_threads", 0),
    ],
)
def test_config_validation_names_the_field(field, value):
    cfg = HTSEConfig(**{field: value})
    with pytest.raises(ValueError, match=field):
        cfg.validate()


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


def test_selections_stop_before_the_final_iterations():
    cfg = HTSEConfig(iterations=500, selection_interval=50)
    assert [i for i in range(1, 501) if cfg.selects_after(i)] == list(range(50, 500, 50)), (
        "none after the last"
    )
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=200)
    assert [i for i in range(1, 501) if cfg.selects_after(i)] == [50, 100, 150, 200, 250]
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=199)
    assert [i for i in range(1, 501) if cfg.selects_after(i)][-1] == 300
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=None)  # one interval
    assert [i for i in range(1, 501) if cfg.selects_after(i)][-1] == 400
    cfg = HTSEConfig(iterations=40, selection_interval=50, final_iterations=None)
    cfg.validate()  # shorter than an interval: valid, and no selection
    assert not any(cfg.selects_after(i) for i in range(1, 41))


def test_config_round_trips_through_json(tmp_path):
    cfg = HTSEConfig(num_agents=6, num_keep=3, runs=tmp_path)
    run = RecipeRun(cfg, "x")
    saved = json.loads((run.path / "config.json").read_text())
    assert config_from_dict(HTSEConfig, saved) == cfg
    with pytest.raises(ValueError, match="does not know"):
        config_from_dict(PopulationConfig, saved)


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


def test_grade_rollout_of_scripted_agents():
    from tensordict import TensorDict

    env = PointEnv((2, 1), seed=0)
    routes = torch.stack(
        [
            torch.tensor([[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]),
            torch.tensor([[0.7, 0.0], [0.7, 0.0], [0.7, 0.0]]),
        ]
    )[:, None]
    td = waypoint_rollout(env, routes)
    done = td["next", "done"].squeeze(-1)
    mask = ~(done.cumsum(-1) - done.int()).bool()
    td.set(("collector", "mask"), mask)
    assert isinstance(td, TensorDict | type(td))
    evaluation = grade_rollout(td, POINT)
    assert evaluation.reached_goal.tolist() == [True, False]
    assert evaluation.route_classes.tolist() == [1, 0]
    assert evaluation.metrics["success_rate"] == 0.5
    assert evaluation.lengths[0] < evaluation.lengths[1] == 200
    # after its episode the first agent stays where it ended
    torch.testing.assert_close(
        evaluation.positions[0, -1], evaluation.positions[0, evaluation.lengths[0] - 1]
    )


def test_meta_controller_takes_the_config_settings():
    cfg = HTSEConfig(
        num_agents=4, num_keep=2, selection_interval=3, theta=0.3, window=10, envs_per_agent=2,
        steps_per_iteration=8, seed=7, exploration_scale=0.5,
    )  # fmt: skip
    vae = TrajectoryVAE.from_dims(6, z_dim=cfg.z_dim, hidden_size=8)
    z_actor = ZConditionedActor(6, 2, z_dim=cfg.z_dim, return_log_prob=True)
    population = make_population(
        cfg, [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
    )
    controller = make_meta_controller(cfg, z_actor, vae, population)
    assert (controller.num_keep, controller.interval, controller.theta, controller.window) == (2, 3, 0.3, 10)
    assert controller.eval_seed == 8 and controller.exploration_scale == 0.5 and controller.eval_steps == 200
    assert controller.ppo is population.ppo and controller.collector is population.collector
    expected = torch.randn(4, cfg.z_dim, generator=torch.Generator().manual_seed(11))
    assert torch.equal(controller.sample_z(4), expected), "codes drawn from a generator seeded seed + 4"
    population.collector.shutdown()


def test_a_rejected_config_leaves_no_run_directory(tmp_path):
    with pytest.raises(ValueError, match="window"):
        RecipeRun(HTSEConfig(window=400, runs=tmp_path), "htse")
    assert not any(tmp_path.iterdir()), "validation comes before anything is written"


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
