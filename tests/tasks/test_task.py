"""Task: its fields checked, build checks the batch and the behaviour key, from_env, defaults per config."""

from __future__ import annotations

import pytest
import torch

from torchrl_htse.envs import PointEnv
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.tasks import POINT, Task


def make_point(batch_shape, seed=None):
    return PointEnv(batch_shape, seed=seed)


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


@pytest.mark.parametrize("batch_shape", [2.5, (2, 1.0), "2", (), (0, 1)])
def test_build_refuses_a_batch_shape_that_is_not_positive_ints_naming_it(batch_shape):
    with pytest.raises(ValueError, match=r"^batch_shape must be a positive int or a tuple of positive ints"):
        POINT.build(batch_shape)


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
