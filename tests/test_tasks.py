"""Tasks: the Task object, the registry, GymTask on an env nobody here wrote, and grading without success or routes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.collectors._env import static_max_steps
from torchrl_htse.envs import POINT_LAYOUT, PointEnv
from torchrl_htse.experiment import PopulationConfig, grade_rollout
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.modules import make_population_actor
from torchrl_htse.tasks import (
    INTERSECTION,
    MAZE,
    POINT,
    GymTask,
    Task,
    get_task,
    list_tasks,
    register_task,
    resolve_task,
)

ROOT = Path(__file__).resolve().parents[1]
UMAZE = {"continuing_task": False, "reward_type": "dense"}


def make_point(batch_shape, seed=None):
    return PointEnv(batch_shape, seed=seed)


def umaze(**kwargs) -> Task:
    return GymTask(
        "PointMaze_UMaze-v3", position_key="achieved_goal", success_key="success", gym_kwargs=UMAZE, **kwargs
    )


# -- the Task object and the registry -----------------------------------------------------------------
def test_the_three_tasks_are_registered_with_what_the_machinery_asks():
    assert {"point", "maze", "intersection"} <= set(list_tasks())
    assert (
        get_task("point") is POINT and get_task("maze") is MAZE and get_task("intersection") is INTERSECTION
    )
    assert (POINT.max_steps, MAZE.max_steps, INTERSECTION.max_steps) == (200, 400, 80)
    assert POINT.arena == POINT_LAYOUT.arena and POINT.route_names == ("did not pass", "above", "below")
    assert INTERSECTION.one_simulation_per_process and not POINT.one_simulation_per_process
    assert not INTERSECTION.archive_metrics and INTERSECTION.time_aligned


def test_the_point_default_is_the_one_the_recipe_had():
    """The POINT HTSE recipe's settings before tasks carried them: a move must not change a result."""
    cfg = HTSEConfig.for_task("point")
    expected = {
        "selection_interval": 50, "steps_per_iteration": 100, "iterations": 700, "eval_interval": 25,
        "checkpoint_interval": 25, "final_iterations": None, "gae_lambda": 1.0, "exploration_scale": 1.0,
        "num_agents": 10, "num_keep": 5, "envs_per_agent": 16, "window": 50, "data_frames": 640_000,
        "embedding_steps": 600, "ppo_epochs": 4, "lr": 3e-4, "theta": 0.5,
    }  # fmt: skip
    assert {k: getattr(cfg, k) for k in expected} == expected
    maze = HTSEConfig.for_task("maze")
    assert (maze.selection_interval, maze.iterations, maze.gae_lambda, maze.final_iterations) == (
        100,
        1200,
        1.0,
        0,
    )
    assert maze.elitist and maze.final_recall
    intersection = HTSEConfig.for_task("intersection")
    assert (intersection.window, intersection.exploration_scale, intersection.steps_per_iteration) == (
        30,
        0.3,
        160,
    )


def test_register_get_and_refuse():
    task = Task.from_env(make_point, max_steps=200, name="test_point")
    assert register_task(task) is task and get_task("test_point") is task
    with pytest.raises(ValueError, match="registered already"):
        register_task(task)
    renamed = register_task(task, "test_point_2")
    assert renamed.name == "test_point_2" and get_task("test_point_2").max_steps == 200
    with pytest.raises(ValueError, match="gym:"):
        register_task(task, "gym:mine")
    with pytest.raises(ValueError, match="env must be a registered task"):
        get_task("nowhere")


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"max_steps": 0}, "max_steps"),
        ({"make_env": 3}, "make_env"),
        ({"route_class": lambda episode: episode}, "route_names"),
        ({"arena": (1.0, 0.0, 0.0, 1.0)}, "arena"),
        ({"defaults": {"sac": {}}}, "defaults"),
        ({"success": "yes"}, "success"),
    ],
)
def test_a_malformed_task_fails_naming_the_field(fields, match):
    with pytest.raises(ValueError, match=match):
        Task(**{"name": "bad", "make_env": make_point, "max_steps": 10, **fields})


def test_build_checks_the_batch_and_the_behaviour_key():
    assert POINT.build((2, 3), seed=0).batch_size == (2, 3)
    wrong = Task(name="wrong", make_env=lambda shape, seed=None: PointEnv(4), max_steps=200)
    with pytest.raises(ValueError, match="batch size"):
        wrong.build((2, 3))
    from torchrl.envs import ExcludeTransform, TransformedEnv

    blind = Task(
        name="blind",
        make_env=lambda shape, seed=None: TransformedEnv(PointEnv(shape), ExcludeTransform("position")),
        max_steps=200,
    )
    with pytest.raises(ValueError, match="behaviour key"):
        blind.build((1, 1))


def test_from_env_copies_the_position_key():
    from torchrl.envs import RenameTransform, TransformedEnv

    def elsewhere(shape, seed=None):  # an env that writes its position under another name
        return TransformedEnv(PointEnv(shape, seed=seed), RenameTransform(["position"], ["xy"]))

    task = Task.from_env(elsewhere, max_steps=200, position_key="xy")
    td = task.build((2, 1), seed=0).rollout(3)
    torch.testing.assert_close(td["next", "position"], td["next", "xy"])


def test_task_defaults_must_be_fields_of_the_config():
    task = Task(name="typo", make_env=make_point, max_steps=200, defaults={"htse": {"windw": 10}})
    with pytest.raises(ValueError, match="windw"):
        HTSEConfig.for_task(task)


# -- gymnasium ids --------------------------------------------------------------------------------------
def test_gym_task_flattens_dict_observations_copies_the_position_and_reads_success():
    task = umaze(max_steps=20)
    assert task.name == "gym:PointMaze_UMaze-v3" and task.max_steps == 20 and task.success is not None
    env = task.build((2, 2), seed=0)
    check_env_specs(env)
    td = env.rollout(45, break_when_any_done=False)  # past two cuts at 20 steps
    assert td["observation"].shape == (2, 2, 45, 8) and td["observation"].dtype == torch.float32
    position = td["next", "position"]
    torch.testing.assert_close(position, td["next", "observation"][..., :2])  # achieved_goal sorts first
    assert td["next", "success"].dtype == torch.bool
    assert td["next", "truncated"].sum() == 2 * 2 * 2, "cut at 20 steps, twice per env"
    env.close()
    assert GymTask("PointMaze_UMaze-v3", position_key="achieved_goal").max_steps == 300, "the id's own limit"


def test_gym_task_refuses_what_it_cannot_build():
    with pytest.raises(ValueError, match="no gymnasium id"):
        GymTask("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="position_key"):
        GymTask("PointMaze_UMaze-v3", position_key="nose").build((1, 1))
    with pytest.raises(ValueError, match="position_key"):
        resolve_task("gym:PointMaze_UMaze-v3")
    with pytest.raises(ValueError, match="gym_kwargs must be a JSON object"):
        resolve_task("gym:PointMaze_UMaze-v3", position_key="achieved_goal", gym_kwargs="{oops")
    with pytest.raises(ValueError, match="gym_kwargs"):
        PopulationConfig(
            env="gym:PointMaze_UMaze-v3", position_key="achieved_goal", gym_kwargs="[1]"
        ).validate()


def test_gym_task_collects_through_many_partial_resets():
    task = umaze(max_steps=7)
    env = task.build((2, 2), seed=1)
    actor = make_population_actor(
        [_net(8) for _ in range(2)], env.action_spec_unbatched
    )  # two agents, two envs each
    collector = PopulationCollector(env, actor, frames_per_batch=2 * 2 * 10, total_frames=2 * 2 * 30,
                                    eval_env=task.build((2, 1), seed=2), eval_steps=task.max_steps)  # fmt: skip
    batches = list(collector)
    steps = torch.cat([b["step_count"].squeeze(-1) for b in batches], -1)
    assert steps.shape == (2, 2, 30) and steps.max() == 6 and (steps == 0).sum() > 2 * 2 * 3
    rollout = collector.evaluate(seed=0)
    collector.shutdown()
    assert rollout.shape == (2, 1, 7), "evaluation runs the task's max_steps"


def test_evaluation_steps_come_from_the_collector_not_an_unstarted_batched_env():
    env = SerialEnv(2, lambda: umaze(max_steps=5).build((1,)))
    assert static_max_steps(env) is None, "an unstarted SerialEnv is not asked (it recursed)"
    assert static_max_steps(PointEnv(2)) == 200
    actor = make_population_actor([_net(8) for _ in range(2)], umaze().build((1, 1)).action_spec_unbatched)
    collector = PopulationCollector(
        umaze().build((2, 1)), actor, frames_per_batch=2, eval_env=env, eval_steps=4
    )
    assert collector.evaluate(seed=0).shape == (2, 1, 4)
    collector.eval_steps = None
    with pytest.raises(ValueError, match="eval_steps"):
        collector.evaluate(seed=0)
    collector.shutdown()


def _net(obs_dim: int):
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn

    return TensorDictModule(
        nn.Sequential(nn.Linear(obs_dim, 4), NormalParamExtractor()), ["observation"], ["loc", "scale"]
    )


# -- grading what any task has ------------------------------------------------------------------------------
def test_a_task_without_success_or_routes_is_graded_on_returns_and_behaviour():
    bare = Task.from_env(make_point, max_steps=3, name="bare")
    positions = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 0.5]]).view(3, 1, 1, 2).expand(3, 1, 3, 2)
    td = TensorDict(
        {
            ("next", "reward"): torch.tensor([-1.0, -2.0, -3.0]).view(3, 1, 1, 1).expand(3, 1, 3, 1),
            ("next", "position"): positions,
            ("collector", "mask"): torch.ones(3, 1, 3, dtype=torch.bool),
        },
        [3, 1, 3],
    )
    ev = grade_rollout(td, bare)
    assert ev.reached_goal is None and ev.route_classes is None and ev.route_name_of(0) is None
    m = ev.metrics
    assert not {"success_rate", "routes", "routes_successful"} & set(m)
    assert m["median_return"] == -6.0 and m["vendi_score"] > 2.5
    assert m["coverage"] == 0.03, "3 final positions in 3 cells of a grid on bounds derived from the data"
    assert m["qd_score"] == pytest.approx(3.0 + 6.0), "offset: the lowest return (-9), so cells give 6, 3, 0"


# -- the example (the docs' code blocks run in tests/test_readme.py) ---------------------------------
@pytest.mark.slow  # the same path as test_recipes.py::test_htse_runs_on_a_gymnasium_maze, through the example
def test_own_env_example_runs_htse_on_point_maze(tmp_path):
    example = ROOT / "examples" / "htse_own_env.py"
    assert len(example.read_text().splitlines()) <= 40
    result = subprocess.run(
        [sys.executable, str(example), "--tiny"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["task"] == "umaze" and "success_rate" in summary["final"]
    assert all(v == v for v in summary["final"].values()), summary["final"]
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [2]


def test_the_equal_tuning_picks_reach_the_baselines_configs():
    """``benchmarks/results/tuning_<env>/choice.md``'s picks are what the baseline recipes run."""
    from torchrl_htse.baselines.dvd import DvDConfig
    from torchrl_htse.baselines.qd import QDConfig

    assert DvDConfig.for_task("maze").gae_lambda == 1.0
    assert DvDConfig.for_task("intersection").gae_lambda == 1.0
    assert QDConfig.for_task("intersection").gae_lambda == 0.95
    assert QDConfig.for_task("maze").gae_lambda == 0.95 and QDConfig.for_task("point").gae_lambda == 1.0
    assert HTSEConfig.for_task("intersection").gae_lambda == 0.95, "the tasks' entries are per method"
