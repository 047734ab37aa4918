"""GymTask on a gymnasium env nobody here wrote (PointMaze), and the example that runs HTSE on it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from helpers import ROOT
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.collectors._env import static_max_steps
from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import PopulationConfig
from torchrl_htse.modules import make_population_actor
from torchrl_htse.tasks import GymTask, Task, resolve_task

UMAZE = {"continuing_task": False, "reward_type": "dense"}


def umaze(**kwargs) -> Task:
    return GymTask(
        "PointMaze_UMaze-v3", position_key="achieved_goal", success_key="success", gym_kwargs=UMAZE, **kwargs
    )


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


def test_building_a_gymnasium_maze_leaves_nothing_in_the_temporary_folder(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # gymnasium-robotics writes its model files there
    env = umaze(max_steps=5).build((1, 2), seed=0)
    assert env.rollout(5)["next", "position"].shape == (1, 2, 5, 2), "the env steps without its model file"
    env.close()
    assert list(tmp_path.iterdir()) == [] and tempfile.tempdir == str(tmp_path)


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


def test_gym_task_refuses_discrete_actions_and_kwargs_gymnasium_refuses_naming_them():
    with pytest.raises(ValueError, match=r"^env: 'CartPole-v1' has discrete actions .* a Box action space"):
        GymTask("CartPole-v1", position_key="observation").build((1, 1))
    with pytest.raises(ValueError, match=r"^gym_kwargs: 'Pendulum-v1' refuses \{'bogus': 1\} \(.*bogus"):
        GymTask("Pendulum-v1", position_key="observation", gym_kwargs={"bogus": 1}).build((1, 1))


def test_a_success_key_no_step_has_warns_instead_of_reading_false_silently():
    env = GymTask("Pendulum-v1", position_key="observation", success_key="sucess").build((1, 1), seed=0)
    with pytest.warns(UserWarning, match=r"success_key: 'sucess' is not in the info of two steps in a row"):
        td = env.rollout(3)
    assert not td["next", "sucess"].any()
    env.close()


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
