"""Scripted waypoint routes: reference trajectories for tests, demos and figures."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .. import _keys as K
from ._navigation import NavigationEnv


def waypoint_rollout(
    env: NavigationEnv, waypoints: torch.Tensor, max_steps: int | None = None, *, tolerance: float = 0.05
) -> TensorDictBase:
    """Roll out a scripted policy that steers every copy through a sequence of waypoints.

    The action points at the current waypoint, saturated to ``[-1, 1]``; a waypoint counts as
    reached within ``tolerance`` and the last one is kept. The rollout stops when every copy is done.

    Args:
        env: a navigation environment.
        waypoints: ``[W, 2]`` (the same route for every copy) or ``[*env.batch_size, W, 2]``.
        max_steps: number of steps (default: the env's episode length).
        tolerance: distance at which a waypoint counts as reached.

    Returns:
        The rollout, ``[*env.batch_size, T]``, as :meth:`EnvBase.rollout` returns it.

    Examples:
        >>> from torchrl_htse.envs import PointEnv
        >>> env = PointEnv(2, seed=0)
        >>> td = waypoint_rollout(env, torch.tensor([[-0.75, 0.7], [0.25, 0.7], [0.7, 0.0]]))
        >>> bool(td["next", "terminated"].any(-2).all()), env.route_class(td["next", "position"]).tolist()
        (True, [1, 1])
    """
    waypoints = torch.as_tensor(waypoints, dtype=torch.float32)
    batch = env.batch_size
    if waypoints.ndim == 2:
        waypoints = waypoints.expand(*batch, *waypoints.shape)
    if waypoints.ndim < 2 or waypoints.shape[-1] != 2 or waypoints.shape[:-2] != batch:
        raise ValueError(
            f"waypoints must have shape [W, 2] or [*{tuple(batch)}, W, 2], got {tuple(waypoints.shape)}"
        )
    step_size = env.simulator.max_speed * env.simulator.dt
    last = waypoints.shape[-2] - 1
    index = torch.zeros(batch, dtype=torch.long)

    def policy(td: TensorDictBase) -> TensorDictBase:
        nonlocal index
        pos = td.get(K.POSITION)
        target = waypoints.gather(-2, index[..., None, None].expand(*batch, 1, 2)).squeeze(-2)
        reached = (target - pos).norm(dim=-1) < tolerance
        index = torch.where(reached & (index < last), index + 1, index)
        target = waypoints.gather(-2, index[..., None, None].expand(*batch, 1, 2)).squeeze(-2)
        td.set(K.ACTION, ((target - pos) / step_size).clamp(-1.0, 1.0))
        return td

    return env.rollout(
        max_steps or env.max_steps, policy, break_when_all_done=True, break_when_any_done=False
    )
