"""Scripted drivers for the intersection task: reference behaviours for tests, demos and figures."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .. import _keys as K
from ._intersection import IntersectionEnv
from ._intersection_styles import LANE_HALF_WIDTH, ROAD_HALF_WIDTH

#: Names of the scripted drivers accepted by :func:`scripted_rollout`.
SCRIPTED_DRIVERS: tuple[str, ...] = ("rush", "wait")


def rush_action(td: TensorDictBase) -> torch.Tensor:
    """Full throttle whatever the traffic (a *blind* rush): action ``+1`` for every copy."""
    return torch.ones_like(td.get(K.SPEED))


class WaitDriver:
    """Yield to every crossing car: approach, stop before the crossing, go once every car has passed.

    While any crossing car of the episode has not yet passed the ego's lane, the ego approaches at up
    to ``approach_speed`` and brakes (at half its maximum deceleration) to stand ``margin`` metres
    before the crossing road; once all have passed, it accelerates at full throttle. It reads the
    env's physical outputs (``position``, ``speed``, ``traffic_position``, ``traffic_mask``), and tells
    a car's direction from its side of the road (southbound cars drive at ``x < 0``).

    Args:
        env: the environment it drives.

    Keyword Args:
        approach_speed: cruising speed (m/s) towards the stop point. Default: 8.
        margin: metres between the ego's front and the crossing road when it stops. Default: 1.5.
    """

    def __init__(self, env: IntersectionEnv, *, approach_speed: float = 8.0, margin: float = 1.5) -> None:
        if not 0 < approach_speed <= env.ego_type.max_speed:
            raise ValueError(f"approach_speed must be in (0, {env.ego_type.max_speed}], got {approach_speed}")
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        self.env = env
        self.approach_speed = approach_speed
        half = env.ego_type.length / 2
        self.stop_x = -(ROAD_HALF_WIDTH + margin + half)  # ego centre when it stands at the stop point
        self.passed_distance = LANE_HALF_WIDTH + env.car_type.length / 2

    def pending(self, td: TensorDictBase) -> torch.Tensor:
        """Whether some crossing car has not yet passed the ego's lane, ``[..., 1]`` bool."""
        cars, mask = td.get(K.TRAFFIC_POSITION), td.get(K.TRAFFIC_MASK)
        lane_y = td.get(K.POSITION)[..., 1:2]
        southbound = cars[..., 0] < 0
        ahead = torch.where(southbound, cars[..., 1] - lane_y, lane_y - cars[..., 1])  # > 0 before the lane
        return (mask & (ahead > -self.passed_distance)).any(-1, keepdim=True)

    def action(self, td: TensorDictBase) -> torch.Tensor:
        """Action ``[..., 1]`` for the state in ``td``."""
        env = self.env
        x, speed = td.get(K.POSITION)[..., :1], td.get(K.SPEED)
        brake = 0.5 * env.ego_type.decel
        desired = torch.sqrt((2 * brake * (self.stop_x - x)).clamp_min(0.0)).clamp_max(self.approach_speed)
        accel = (desired - speed) / env.dt
        hold = torch.where(accel >= 0, accel / env.ego_type.accel, accel / env.ego_type.decel).clamp(
            -1.0, 1.0
        )
        return torch.where(self.pending(td), hold, torch.ones_like(hold))

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(K.ACTION, self.action(td))


def scripted_rollout(env: IntersectionEnv, driver: str, max_steps: int | None = None) -> TensorDictBase:
    """Roll out a scripted driver in every copy until every copy is done (or ``max_steps``).

    Args:
        env: the environment (reset by the rollout).
        driver: ``"rush"`` (full throttle, blind to traffic) or ``"wait"`` (:class:`WaitDriver`).
        max_steps: number of steps (default: the env's episode length).

    Returns:
        The rollout ``[*env.batch_size, T]`` as :meth:`EnvBase.rollout` returns it; copies that are done
        are not reset (their later steps are past the episode's end).

    Examples:
        >>> from torchrl_htse.envs import CrossingTraffic, intersection_style_class, INTERSECTION_STYLES
        >>> late = CrossingTraffic(cars=1, first_arrival=(7.0, 8.0))
        >>> with IntersectionEnv(2, traffic=late, seed=0) as env:
        ...     td = scripted_rollout(env, "rush")
        >>> [INTERSECTION_STYLES[c] for c in intersection_style_class(td).tolist()]
        ['rush', 'rush']
    """
    if driver == "rush":
        policy = lambda td: td.set(K.ACTION, rush_action(td))  # noqa: E731
    elif driver == "wait":
        policy = WaitDriver(env)
    else:
        raise ValueError(f"driver must be one of {SCRIPTED_DRIVERS}, got {driver!r}")
    return env.rollout(
        max_steps or env.max_steps,
        policy,
        break_when_any_done=False,
        break_when_all_done=True,
        auto_reset=True,
    )
