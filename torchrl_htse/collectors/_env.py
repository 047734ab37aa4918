"""Bringing an environment into the population layout: batch size [N] or [N, E], agent first."""

from __future__ import annotations

import functools
from collections.abc import Callable
from inspect import getattr_static

from tensordict import TensorDictBase
from torchrl.envs import BatchSizeTransform, EnvBase, TransformedEnv

__all__ = ["as_population_env"]


def _reshape(tensordict: TensorDictBase, shape: tuple[int, int]) -> TensorDictBase:
    return tensordict.reshape(shape)


class PopulationLayout(BatchSizeTransform):
    """Lays a flat ``[N * E]`` batch out as ``[N, E]``, agent-major, in both directions.

    TorchRL's :class:`~torchrl.envs.BatchSizeTransform` reshapes what the env returns but not the
    ``"_reset"`` mask of a partial reset on its way in, so a flat :class:`~torchrl.envs.SerialEnv` or
    :class:`~torchrl.envs.ParallelEnv` below it received an ``[N, E]`` mask at its first auto-reset and failed;
    here the reset input is flattened back to the env's batch like every other input.
    """

    enable_inv_on_reset = True

    def __init__(self, shape: tuple[int, int]) -> None:
        super().__init__(reshape_fn=functools.partial(_reshape, shape=tuple(shape)))


def as_population_env(env: EnvBase, num_agents: int, *, name: str = "env") -> EnvBase:
    """Returns ``env`` with a leading agent dimension of size ``num_agents``.

    An environment of batch size ``[N]`` or ``[N, E]`` is returned as it is. A flat batch
    ``[N * E]`` (e.g. ``ParallelEnv(N * E, make_env)`` or a vectorised gymnasium env) is reshaped to
    ``[N, E]`` with :class:`~torchrl.envs.BatchSizeTransform`, agent-major: environments
    ``i * E, ..., (i + 1) * E - 1`` belong to agent ``i``.

    Args:
        env: a batched TorchRL environment.
        num_agents: the population size N.

    Keyword Args:
        name: the argument name used in error messages.

    Raises:
        ValueError: if ``env`` is not an EnvBase or its batch size cannot be laid out as ``[N, E]``.

    Examples:
        >>> from torchrl_htse.envs import PointEnv
        >>> as_population_env(PointEnv(12), 3).batch_size
        torch.Size([3, 4])
        >>> as_population_env(PointEnv((3, 4)), 3).batch_size
        torch.Size([3, 4])
    """
    if not isinstance(env, EnvBase):
        raise ValueError(f"{name}: expected a TorchRL EnvBase, got {type(env).__name__}.")
    batch = env.batch_size
    if len(batch) in (1, 2) and batch[0] == num_agents:
        return env
    if len(batch) == 1 and batch[0] > num_agents and batch[0] % num_agents == 0:
        shape = (num_agents, batch[0] // num_agents)
        return TransformedEnv(env, PopulationLayout(shape))
    raise ValueError(
        f"{name}: expected an environment of batch size [N], [N, E] or [N * E] with N = num_agents = "
        f"{num_agents} (the policy's population size), got batch_size={list(batch)}. Build it as e.g. "
        "PointEnv((N, E)), SerialEnv(N, make_env) or ParallelEnv(N * E, make_env)."
    )


def population_env_factory(create_env_fn: Callable[[], EnvBase], num_agents: int) -> EnvBase:
    """Worker-side factory: ``as_population_env(create_env_fn(), num_agents)`` (picklable via partial)."""
    env = create_env_fn()
    try:
        return as_population_env(env, num_agents, name="create_env_fn()")
    except ValueError:
        if isinstance(env, EnvBase) and not env.is_closed:
            env.close()
        raise


def static_max_steps(env: EnvBase) -> int | None:
    """``env.max_steps`` where the env defines one, without waking a batched env's workers (else None)."""
    try:
        getattr_static(env, "max_steps")
    except AttributeError:
        return None
    value = env.max_steps
    return value if isinstance(value, int) and not isinstance(value, bool) else None
