"""The registered gymnasium ids: gymnasium's checker, the batched env's dynamics, TorchRL's GymEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_htse.envs import PointEnv


def test_gymnasium_ids_pass_gymnasiums_checker():
    for env_id in ["torchrl_htse/Point-v0", "torchrl_htse/Maze-v0"]:
        env = gym.make(env_id)
        gym_check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert obs.shape == (6,) and info["position"].shape == (2,)


def test_gymnasium_env_has_the_same_dynamics_as_the_batched_env():
    """One source of truth: same seed and actions give the same trajectory in both."""
    gym_env = gym.make("torchrl_htse/Point-v0")
    obs, _ = gym_env.reset(seed=11)
    env = PointEnv(1, seed=11)
    td = env.reset()
    np.testing.assert_allclose(obs, td["observation"][0].numpy(), atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, size=2).astype(np.float32)
        obs, reward, *_ = gym_env.step(a)
        td["action"] = torch.from_numpy(a)[None]
        td = env.step(td)
        np.testing.assert_allclose(obs, td["next", "observation"][0].numpy(), atol=1e-6)
        np.testing.assert_allclose(reward, td["next", "reward"].item(), rtol=1e-5)
        td = td["next"]


def test_gymnasium_id_in_torchrl_gymenv():
    env = GymEnv("torchrl_htse/Point-v0")
    check_env_specs(env)
    serial = SerialEnv(2, lambda: GymEnv("torchrl_htse/Maze-v0"))
    td = serial.rollout(5)
    assert td["next", "observation"].shape == (2, 5, 6)
    serial.close()
