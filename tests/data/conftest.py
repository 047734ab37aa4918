"""Fixtures of the data tests: a fixed seed for every test, POINT rollouts."""

from __future__ import annotations

import pytest
import torch

from torchrl_htse.envs import PointEnv, waypoint_rollout


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def point_rollout():
    """Four POINT episodes of 200 steps (random actions) and two scripted ones that reach the goal early."""
    env = PointEnv(4, seed=0)
    random = env.rollout(200, break_when_any_done=False)
    scripted_env = PointEnv(2, seed=1)
    scripted = waypoint_rollout(scripted_env, torch.tensor([[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]), 200)
    return random, scripted
