"""Driving styles of the intersection task: rush ahead of the crossing car, or wait and let it pass."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .. import _keys as K
from ._routes import first_crossing_index

#: Driving styles, indexed by :func:`style_class`.
#:
#: * ``rush``: crossed before any crossing car passed in front of the ego (paper Fig. 5a);
#: * ``wait``: a crossing car passed in front of the ego while the ego was slow (at most
#:   ``wait_speed``), then the ego crossed (paper Fig. 5b);
#: * ``cruise``: crossed behind a crossing car without slowing for it;
#: * ``collision``: collided;
#: * ``stall``: never entered the crossing.
INTERSECTION_STYLES: tuple[str, ...] = ("rush", "wait", "cruise", "collision", "stall")

#: Geometry of the committed network (metres): half-width of the crossing road, half-width of a lane.
ROAD_HALF_WIDTH = 3.2
LANE_HALF_WIDTH = 1.6
VEHICLE_LENGTH = 5.0


def style_class(
    trajectories: TensorDictBase,
    *,
    wait_speed: float = 3.0,
    road_half_width: float = ROAD_HALF_WIDTH,
    lane_half_width: float = LANE_HALF_WIDTH,
    vehicle_length: float = VEHICLE_LENGTH,
) -> torch.Tensor:
    """Driving style of each trajectory of :class:`~torchrl_htse.envs.IntersectionEnv` (index into :data:`INTERSECTION_STYLES`).

    The ego *enters the crossing* at the first step its body reaches the crossing road
    (``x > -(road_half_width + vehicle_length / 2)``). A crossing car is *in the ego's path* at a step
    when its body overlaps the ego's lane on the crossing road. Then, in this order: a collision gives
    ``collision``; never entering gives ``stall``; no car in the ego's path before it entered gives
    ``rush``; a car in its path before it entered, at a step when the ego's speed was at most
    ``wait_speed``, gives ``wait``; otherwise ``cruise``. Only the steps up to the first ``done`` count.

    Args:
        trajectories: a rollout ``[..., T]`` of the env (its ``"next"`` entries are used), or a
            TensorDict ``[..., T]`` with ``position``, ``speed``, ``traffic_position``, ``traffic_mask``,
            ``collision`` and optionally ``done``.

    Keyword Args:
        wait_speed: speed (m/s) at or below which the ego counts as waiting. Default: 3.
        road_half_width, lane_half_width, vehicle_length: geometry (metres); the defaults are the
            committed network's.

    Returns:
        ``LongTensor[...]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> T = 60
        >>> t = torch.arange(T, dtype=torch.float32)
        >>> def trajectory(ego_x, speed, car_y):  # one ego, one southbound car at x = -1.6
        ...     return TensorDict(
        ...         position=torch.stack([ego_x, torch.full((T,), -1.6)], -1),
        ...         speed=speed[:, None],
        ...         traffic_position=torch.stack([torch.full((T,), -1.6), car_y], -1)[:, None],
        ...         traffic_mask=torch.ones(T, 1, dtype=torch.bool),
        ...         collision=torch.zeros(T, 1, dtype=torch.bool),
        ...         batch_size=[T],
        ...     )
        >>> car_y = 60.0 - 1.4 * t  # in the ego's path at steps 42-46
        >>> rush = trajectory(-50 + 1.4 * t, torch.full((T,), 14.0), car_y)  # enters the crossing at step 32
        >>> stop = t < 47  # stands at x = -20 until step 47, enters at step 58
        >>> wait = trajectory(torch.where(stop, -20.0, -20 + 1.4 * (t - 47)), torch.where(stop, 0.0, 14.0), car_y)
        >>> [INTERSECTION_STYLES[c] for c in style_class(torch.stack([rush, wait])).tolist()]
        ['rush', 'wait']
    """
    td = trajectories.get(K.NEXT) if K.NEXT in trajectories.keys() else trajectories
    needed = (K.POSITION, K.SPEED, K.TRAFFIC_POSITION, K.TRAFFIC_MASK, K.COLLISION)
    missing = [key for key in needed if key not in td.keys()]
    if missing:
        raise ValueError(f"trajectories must hold the intersection env's outputs {needed}; missing {missing}")
    position, speed = td.get(K.POSITION), td.get(K.SPEED)[..., 0]
    cars, mask, collision = td.get(K.TRAFFIC_POSITION), td.get(K.TRAFFIC_MASK), td.get(K.COLLISION)[..., 0]
    if position.ndim < 2 or position.shape[-1] != 2:
        raise ValueError(
            f"trajectories must have a time dimension: position [..., T, 2], got {tuple(position.shape)}"
        )
    steps = position.shape[-2]
    valid = torch.ones_like(collision)
    if K.DONE in td.keys():
        done = td.get(K.DONE)[..., 0].long()
        valid = (done.cumsum(-1) - done) == 0  # up to and including the first done
    collided = (collision & valid).any(-1)
    entered = (position[..., 0] > -(road_half_width + vehicle_length / 2)) & valid
    enter_step, has_entered = first_crossing_index(entered)
    in_path = (
        mask
        & (cars[..., 0].abs() < road_half_width)
        & ((cars[..., 1] - position[..., None, 1]).abs() < lane_half_width + vehicle_length / 2)
    ).any(-1)
    before = torch.arange(steps, device=position.device) < enter_step[..., None]
    passed = (in_path & before & valid).any(-1)
    waited = (in_path & before & valid & (speed <= wait_speed)).any(-1)
    style = torch.where(waited, INTERSECTION_STYLES.index("wait"), INTERSECTION_STYLES.index("cruise"))
    style = torch.where(passed, style, INTERSECTION_STYLES.index("rush"))
    style = torch.where(has_entered, style, INTERSECTION_STYLES.index("stall"))
    return torch.where(collided, INTERSECTION_STYLES.index("collision"), style)
