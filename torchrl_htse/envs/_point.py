"""POINT: a wall between start and goal that traps straight-line greed."""

from __future__ import annotations

import torch

from ._layout import Box, NavigationLayout
from ._navigation import NavigationEnv
from ._routes import first_crossing_index

#: x of the wall between start and goal. An agent heading straight for the goal ends against its middle,
#: 0.75 from the goal (about -137 over 200 steps); going round costs about -60 along scripted waypoints, less
#: for a trained agent: deceptive, as the reward only gets worse on the way to either end of the wall, but
#: with a clear optimum.
_WALL_X = 0.0
#: Half-length of the wall (it spans ``y`` in ``[-0.5, 0.5]``, plus its thickness).
_WALL_HALF_LENGTH = 0.5
_T = 0.05  # half-thickness of the wall

POINT_LAYOUT = NavigationLayout(
    name="point",
    arena=(-1.0, 1.0, -1.0, 1.0),
    walls=(Box(_WALL_X, 0.0, _T, _WALL_HALF_LENGTH + _T),),
    start_low=(-0.85, -0.1),
    start_high=(-0.7, 0.1),
    goal=(0.7, 0.0),
    goal_radius=0.1,
    max_steps=200,
)

#: Route classes of POINT, indexed by :func:`point_route_class`.
POINT_ROUTES: tuple[str, ...] = ("did not pass", "above", "below")


def point_route_class(positions: torch.Tensor) -> torch.Tensor:
    """Which way round the wall each trajectory went: 0 did not pass, 1 above, 2 below.

    A trajectory has passed the wall once it is beyond it (``x > 0 + half-thickness``);
    its class is the side (sign of y) at the first such step. Symmetric about ``y = 0``, so the two
    ways round are equally long.

    Args:
        positions: ``[..., T, 2]`` xy positions.

    Returns:
        ``LongTensor[...]`` of indices into :data:`POINT_ROUTES`.

    Examples:
        >>> t = torch.linspace(0, 1, 50)
        >>> above = torch.stack([-0.8 + 1.6 * t, 0.8 * torch.sin(torch.pi * t)], -1)
        >>> below = above * torch.tensor([1.0, -1.0])
        >>> stuck = torch.stack([-0.8 + 0.6 * t, 0 * t], -1)
        >>> point_route_class(torch.stack([above, below, stuck])).tolist()
        [1, 2, 0]
    """
    positions = _check_positions(positions)
    beyond = positions[..., 0] > _WALL_X + _T
    idx, passed = first_crossing_index(beyond)
    y = positions[..., 1].gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    side = torch.where(y >= 0, 1, 2)
    return torch.where(passed, side, 0)


def _check_positions(positions: torch.Tensor) -> torch.Tensor:
    if not isinstance(positions, torch.Tensor) or positions.ndim < 2 or positions.shape[-1] != 2:
        shape = tuple(positions.shape) if isinstance(positions, torch.Tensor) else type(positions).__name__
        raise ValueError(f"positions must be a tensor of shape [..., T, 2], got {shape}")
    return positions


class PointEnv(NavigationEnv):
    """POINT (paper Sec. IV-A): reach the goal on the right from a random start on the left.

    A wall, invisible to the agent, lies between start and goal: heading straight for the goal ends
    against its middle, and every step towards either end of it first costs reward. It can be passed
    above or below by routes of equal length. 200 steps per episode; see :class:`NavigationEnv` for observation, action, reward.

    Args:
        num_envs: number of copies, an int or a batch shape such as ``(agents, envs_per_agent)``.

    Keyword Args:
        see :class:`NavigationEnv`.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = PointEnv(8, seed=0)
        >>> check_env_specs(env)
        >>> td = env.rollout(10)
        >>> td["next", "position"].shape
        torch.Size([8, 10, 2])
        >>> PointEnv((2, 4)).batch_size
        torch.Size([2, 4])
    """

    routes = POINT_ROUTES

    def __init__(self, num_envs: int | tuple[int, ...] = 1, **kwargs) -> None:
        super().__init__(POINT_LAYOUT, num_envs, **kwargs)

    @staticmethod
    def route_class(positions: torch.Tensor) -> torch.Tensor:
        """See :func:`point_route_class`."""
        return point_route_class(positions)
