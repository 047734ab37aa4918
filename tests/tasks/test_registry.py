"""The task registry: register_task, get_task, and what they refuse."""

from __future__ import annotations

import pytest

from torchrl_htse.envs import PointEnv
from torchrl_htse.tasks import Task, get_task, register_task


def make_point(batch_shape, seed=None):
    return PointEnv(batch_shape, seed=seed)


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
