"""as_population_env: flat, nested and batched environments (Serial, Parallel, gymnasium) laid out agent
first for the collector, through partial resets."""

from __future__ import annotations

import functools

import pytest
import torch
from helpers import make_net, make_point_actor
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv
from torchrl.envs.utils import ExplorationType
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_htse.collectors import PopulationCollector, as_population_env
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import make_population_actor

N, E = 3, 4


def make_pendulum() -> GymEnv:
    return GymEnv("Pendulum-v1")


def make_short_pendulum(max_steps: int):
    """Pendulum cut at ``max_steps``: envs with different limits reset at different steps (partial resets)."""
    from torchrl.envs import StepCounter, TransformedEnv

    return TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps))


def test_flat_env_batch_is_laid_out_agent_major():
    """PointEnv(N * E) gives the same data as PointEnv((N, E)): env i * E + j is agent i's env j."""

    def collect(env):
        actor, _ = make_point_actor(seed=0)
        collector = PopulationCollector(
            env, actor, frames_per_batch=N * E * 6, exploration_type=ExplorationType.DETERMINISTIC
        )
        data = next(iter(collector))
        collector.shutdown()
        return data

    flat, shaped = collect(PointEnv(N * E, seed=4)), collect(PointEnv((N, E), seed=4))
    assert flat.batch_size == shaped.batch_size == (N, E, 6)
    torch.testing.assert_close(flat["next", "observation"], shaped["next", "observation"])
    assert as_population_env(PointEnv((N, E)), N).batch_size == (N, E)


@pytest.mark.parametrize("batched", ["serial", "parallel"])
def test_flat_batched_env_lays_out_through_many_partial_resets(batched):
    """A flat [N * E] SerialEnv / ParallelEnv reshaped to [N, E] survives auto-resets of some of its envs."""
    limits = [2, 3, 4, 5]  # env k ends its episodes every limits[k] steps
    factories = [functools.partial(make_short_pendulum, m) for m in limits]
    env = (
        SerialEnv(4, factories) if batched == "serial" else ParallelEnv(4, factories, mp_start_method="spawn")
    )
    actor = make_population_actor([make_net(3, 1) for _ in range(2)], make_pendulum().action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=4 * 6, total_frames=4 * 6 * 3)
    batches = list(collector)
    collector.shutdown()
    assert [b.batch_size for b in batches] == [torch.Size([2, 2, 6])] * 3
    steps = torch.cat([b["step_count"].squeeze(-1) for b in batches], -1).reshape(4, -1)  # [N * E, T]
    for k, limit in enumerate(limits):
        expected = torch.arange(steps.shape[-1]) % limit  # 18 steps: several episodes of each env
        assert steps[k].tolist() == expected.tolist(), f"env {k} (episodes of {limit} steps)"


# --- other environments -------------------------------------------------------------------------
def test_serial_env_of_gym_pendulum_gives_one_env_per_agent():
    env = SerialEnv(N, make_pendulum)
    actor = make_population_actor([make_net(3, 1) for _ in range(N)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=N * 10, total_frames=N * 10)
    data = next(iter(collector))
    collector.shutdown()
    assert data.batch_size == (N, 1, 10)
    assert data["action"].abs().max() <= 2.0  # Pendulum's torque bounds, read from the spec


def test_nested_serial_env_of_mocks_gives_agent_by_env_batch():
    env = SerialEnv(N, functools.partial(SerialEnv, 2, ContinuousActionVecMockEnv))
    assert env.batch_size == (N, 2)
    actor = make_population_actor([make_net(7, 7) for _ in range(N)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=N * 2 * 4, total_frames=N * 2 * 8)
    shapes = [data.batch_size for data in collector]
    collector.shutdown()
    assert shapes == [torch.Size([N, 2, 4])] * 2


def test_parallel_env_of_gym_pendulum():
    env = ParallelEnv(2, make_pendulum, mp_start_method="spawn")
    actor = make_population_actor([make_net(3, 1) for _ in range(2)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=2 * 5, total_frames=2 * 5)
    data = next(iter(collector))
    collector.shutdown()  # closes the environment it was given, as TorchRL's collectors do
    assert env.is_closed
    assert data.batch_size == (2, 1, 5)
