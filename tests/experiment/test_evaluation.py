"""grade_rollout: an Evaluation graded by what the task has (success, route classes, arena), and only that."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.envs import PointEnv, waypoint_rollout
from torchrl_htse.experiment import grade_rollout
from torchrl_htse.tasks import POINT, Task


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


def make_point(batch_shape, seed=None):
    return PointEnv(batch_shape, seed=seed)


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


def test_grade_rollout_refuses_what_is_not_a_task():
    td = TensorDict({("next", "position"): torch.zeros(2, 1, 3, 2)}, [2, 1, 3])
    with pytest.raises(ValueError, match="task must be a Task"):
        grade_rollout(td, "intersection")
