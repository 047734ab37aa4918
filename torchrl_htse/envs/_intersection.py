"""The intersection driving task (paper's HIWAY intersection) on SUMO via libsumo, batched in one simulation."""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_htse._validation import check_batch_shape, check_device, check_positive, check_seed

from .. import _keys as K
from ._intersection_styles import INTERSECTION_STYLES, style_class
from ._intersection_traffic import CrossingTraffic
from ._sumo_network import (
    CAR_TYPE,
    DEFAULT_NET_FILE,
    DEFAULT_ROUTE_FILE,
    EGO_ROUTE,
    EGO_TYPE,
    NORTH_ROUTE,
    ROUTE_START_LANES,
    SOUTH_ROUTE,
    IntersectionTemplate,
    StraightLane,
    copy_name,
)
from ._sumo_session import SumoSession

#: Ego fields of the observation; each observed crossing car adds :data:`CAR_FIELDS`.
EGO_FIELDS: tuple[str, ...] = ("x", "y", "vx", "vy")
#: Fields of one observed crossing car (``present`` is 0 for padding).
CAR_FIELDS: tuple[str, ...] = ("x", "y", "vx", "vy", "present")


class IntersectionEnv(EnvBase):
    """Batched intersection crossing (paper Sec. IV-A, HIWAY): cross without collision, reach the goal.

    ``num_envs`` disconnected copies of a four-arm junction run in ONE SUMO simulation (libsumo), one
    ego car per copy. The ego drives west to east on the minor road; crossing cars drive on the major
    road, which has priority, and never yield. Their arrival times are drawn at every reset from
    :class:`CrossingTraffic`, so rushing through is sometimes safe and sometimes not. The ego's speed is
    set directly with SUMO's safety checks off, so it can collide; collisions in the junction are
    detected by SUMO.

    * observation ``[..., 4 + 5 * observed_cars]``: ego ``[x, y, vx, vy]``, then for each of the nearest
      crossing cars (by distance, padded with zeros) ``[x, y, vx, vy, present]``. Positions are in the
      junction frame (metres, origin at the junction centre) divided by ``position_scale``; velocities
      are divided by the ego's maximum speed. See :attr:`observation_fields`.
    * action ``[..., 1]`` in ``[-1, 1]``: acceleration as a fraction of the ego's maximum acceleration
      (positive) or braking deceleration (negative); the speed stays in ``[0, max_speed]``.
    * reward ``[..., 1]``: ``-|p - goal|^2 / distance_scale^2`` per SUMO step (``p`` the ego's centre; -1
      at the start by default), plus ``collision_reward`` (-50) on a collision (paper); summed over the
      ``frame_skip`` SUMO steps of an env step, up to the one that ends the episode.
    * terminated on reaching the goal (ego centre past ``goal_x``) or on a collision; truncated after
      ``max_steps`` env steps. With ``frame_skip > 1``, an episode that ends inside an env step reports
      the state of the SUMO step that ended it.
    * also written at reset and every step, in metres and m/s: ``position`` ``[..., 2]`` (ego centre),
      ``speed`` ``[..., 1]``, ``traffic_position`` ``[..., cars, 2]`` (every crossing car of the episode,
      in arrival order), ``traffic_mask`` ``[..., cars]`` (car in the network), ``collision`` ``[..., 1]``.

    SUMO starts at the first reset (so building the env in a parent process is cheap and safe), in a
    temporary copy of the committed network tiled ``num_envs`` times. libsumo allows one simulation per
    process: a second IntersectionEnv in the same process fails at its first reset with a message that
    says so; use more copies (``num_envs``) or :class:`torchrl.envs.ParallelEnv` with a plain callable.
    Always :meth:`close` the env (or use it as a context manager) to release SUMO. A failing SUMO call
    raises :class:`~torchrl_htse.envs.SumoSimulationError` naming the simulation time, the copies'
    episode steps and the vehicles present.

    Copies reset independently (``_reset`` masks); each copy draws its traffic from its own generator,
    seeded from :meth:`set_seed` (or ``seed``), so one copy's resets do not change another's traffic.

    Args:
        num_envs: number of copies, an int or a batch shape such as ``(agents, envs_per_agent)``.

    Keyword Args:
        traffic: the crossing traffic (default :class:`CrossingTraffic()`: 2 cars).
        observed_cars: number of nearest crossing cars in the observation (default: ``traffic.cars``).
        max_steps: episode length (env steps) before truncation. Default: 200 (20 s with the defaults).
        step_length: simulated seconds per SUMO step. Default: 0.1. Longer SUMO steps let fast cars pass
            through each other between two collision checks; use ``frame_skip`` for longer env steps.
        frame_skip: SUMO steps per env step, all with the env step's action. Default: 1. With 3, an env
            step is 0.3 s and 30 steps (the paper's embedding window) cover the whole crossing, while
            every SUMO step is still checked for collisions.
        start_x: x of the ego's centre at reset (metres, junction frame). Default: -50.
        goal_x: the goal is reached when the ego's centre passes this x. Default: 40.
        initial_speed: ego speed at reset in m/s. Default: 0.5 (paper).
        collision_reward: reward added on a collision step. Default: -50 (paper).
        distance_scale: length (metres) that scales the distance reward (default: ``goal_x - start_x``).
        position_scale: metres per unit of position in the observation. Default: 50.
        net_file: SUMO network of ONE intersection (default: the committed ``intersection.net.xml``).
        route_file: its vehicle types and routes (default: the committed ``intersection.rou.xml``).
        seed: seed of the traffic generators (without one, drawn from torch's global RNG).
        device: device of the output tensors.

    Examples:
        >>> env = IntersectionEnv(3, seed=0)
        >>> env.observation_spec["observation"].shape, env.action_spec.shape
        (torch.Size([3, 14]), torch.Size([3, 1]))
        >>> td = env.rollout(5)  # starts SUMO
        >>> td["next", "position"].shape, td["next", "traffic_position"].shape
        (torch.Size([3, 5, 2]), torch.Size([3, 5, 2, 2]))
        >>> env.close()  # releases SUMO
    """

    #: Names of the driving styles returned by :meth:`style_class`.
    styles: tuple[str, ...] = INTERSECTION_STYLES
    #: ``frame_skip`` is handled in ``_step`` (TorchRL would otherwise wrap the env in a FrameSkipTransform,
    #: which loses a collision that happens before the last repeated step).
    _has_frame_skip = True

    def __init__(
        self,
        num_envs: int | Sequence[int] = 1,
        *,
        traffic: CrossingTraffic | None = None,
        observed_cars: int | None = None,
        max_steps: int = 200,
        step_length: float = 0.1,
        frame_skip: int = 1,
        start_x: float = -50.0,
        goal_x: float = 40.0,
        initial_speed: float = 0.5,
        collision_reward: float = -50.0,
        distance_scale: float | None = None,
        position_scale: float = 50.0,
        net_file: str | Path = DEFAULT_NET_FILE,
        route_file: str | Path = DEFAULT_ROUTE_FILE,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        batch_size = check_batch_shape("num_envs", num_envs)
        check_seed("seed", seed)
        super().__init__(device=check_device("device", device), batch_size=batch_size)
        self._num = math.prod(batch_size)
        self.traffic = CrossingTraffic() if traffic is None else traffic
        if not isinstance(self.traffic, CrossingTraffic):
            raise ValueError(f"traffic must be a CrossingTraffic, got {type(self.traffic).__name__}")
        if observed_cars is None:
            observed_cars = self.traffic.cars
        if not isinstance(observed_cars, int) or isinstance(observed_cars, bool) or observed_cars < 0:
            raise ValueError(f"observed_cars must be an int >= 0, got {observed_cars!r}")
        if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        self.observed_cars = observed_cars
        self.max_steps = max_steps
        self.step_length = check_positive("step_length", step_length)
        if not isinstance(frame_skip, int) or isinstance(frame_skip, bool) or frame_skip < 1:
            raise ValueError(f"frame_skip must be an int >= 1, got {frame_skip!r}")
        self.frame_skip = frame_skip
        self.position_scale = check_positive("position_scale", position_scale)
        if not (
            isinstance(initial_speed, int | float) and math.isfinite(initial_speed) and initial_speed >= 0
        ):
            raise ValueError(f"initial_speed must be a number >= 0, got {initial_speed!r}")
        if not (isinstance(collision_reward, int | float) and math.isfinite(collision_reward)):
            raise ValueError(f"collision_reward must be a finite number, got {collision_reward!r}")
        self.collision_reward = float(collision_reward)

        self.template = IntersectionTemplate.read(net_file, route_file)
        self.ego_type = self.template.vehicle_types[EGO_TYPE]
        self.car_type = self.template.vehicle_types[CAR_TYPE]
        if not initial_speed <= self.ego_type.max_speed:
            raise ValueError(
                f"initial_speed must be <= the ego's max speed {self.ego_type.max_speed}, got {initial_speed}"
            )
        self.initial_speed = float(initial_speed)
        self._lanes = self.template.lanes
        ego_lane = self._lanes[EGO_ROUTE]
        if abs(ego_lane.direction[0] - 1.0) > 1e-6:
            raise ValueError("net_file: the ego's start lane must point along +x (west to east)")
        self.lane_y = float(ego_lane.start[1])
        for route in (SOUTH_ROUTE, NORTH_ROUTE):
            if abs(abs(self._lanes[route].direction[1]) - 1.0) > 1e-6:
                raise ValueError(f"net_file: the start lane of route {route!r} must run north-south")
        # the whole ego on its start lane, its front before the junction
        lo = ego_lane.start[0] + self.ego_type.length
        hi = ego_lane.start[0] + ego_lane.length - self.ego_type.length / 2
        if not (isinstance(start_x, int | float) and lo <= start_x <= hi):
            raise ValueError(
                f"start_x must lie on the ego's start lane, in [{lo:.1f}, {hi:.1f}] m, got {start_x!r}"
            )
        x_max = self.template.bounds[2] - self.template.centre[0] - self.ego_type.length
        if not (isinstance(goal_x, int | float) and 0 < goal_x <= x_max):
            raise ValueError(f"goal_x must lie past the junction, in (0, {x_max:.1f}] m, got {goal_x!r}")
        self.start_x, self.goal_x = float(start_x), float(goal_x)
        self.goal = np.array([self.goal_x, self.lane_y])
        self.distance_scale = check_positive(
            "distance_scale", self.goal_x - self.start_x if distance_scale is None else distance_scale
        )
        self._car_speed = min(
            self.car_type.max_speed, self._lanes[SOUTH_ROUTE].speed, self._lanes[NORTH_ROUTE].speed
        )
        self._check_traffic_fits()

        self._make_specs()
        self._session: SumoSession | None = None
        self._tmp_dir: Path | None = None
        self._offsets = np.zeros((self._num, 2))
        self._init_state()
        if seed is None:
            seed = int(torch.randint(0, 2**31 - 1, ()).item())
        self.set_seed(seed)

    # -- public helpers -----------------------------------------------------------------------------------
    @property
    def observation_fields(self) -> tuple[str, ...]:
        """Names of the observation's entries, e.g. ``("x", "y", "vx", "vy", "car0_x", ...)``."""
        cars = tuple(f"car{i}_{f}" for i in range(self.observed_cars) for f in CAR_FIELDS)
        return EGO_FIELDS + cars

    @property
    def dt(self) -> float:
        """Simulated seconds per env step (``step_length * frame_skip``)."""
        return self.step_length * self.frame_skip

    @property
    def started(self) -> bool:
        """Whether this env currently runs its SUMO simulation."""
        return self._session is not None and self._session.started

    @staticmethod
    def style_class(trajectories: TensorDictBase, **kwargs) -> torch.Tensor:
        """See :func:`~torchrl_htse.envs.intersection_style_class`."""
        return style_class(trajectories, **kwargs)

    def __enter__(self) -> IntersectionEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close(raise_if_closed=False)

    # -- set-up -------------------------------------------------------------------------------------------
    def _check_traffic_fits(self) -> None:
        if self.traffic.cars == 0:
            return
        for route in (SOUTH_ROUTE, NORTH_ROUTE):
            if self.traffic.directions in (SOUTH_ROUTE, NORTH_ROUTE) and route != self.traffic.directions:
                continue
            lane = self._lanes[route]
            earliest = (self._front_at_crossing(lane) - lane.length) / self._car_speed
            latest = (self._front_at_crossing(lane) - self.car_type.length) / self._car_speed
            if self.traffic.first_arrival[0] < earliest or self.traffic.latest_arrival > latest:
                raise ValueError(
                    f"traffic: arrivals must fall in [{earliest:.2f}, {latest:.2f}] s after reset for a car to start on "
                    f"its {lane.length:.0f} m approach at {self._car_speed:.2f} m/s; got first_arrival="
                    f"{self.traffic.first_arrival} and up to {self.traffic.latest_arrival:.2f} s for the last car"
                )

    def _front_at_crossing(self, lane: StraightLane) -> float:
        """Lane position of a car's front when its centre is on the ego lane's centre line."""
        s_centre = (self.lane_y - lane.start[1]) / lane.direction[1]
        return float(s_centre + self.car_type.length / 2)

    def _make_specs(self) -> None:
        b, dev, m = self.batch_size, self.device, self.traffic.cars
        obs_dim = len(EGO_FIELDS) + len(CAR_FIELDS) * self.observed_cars
        flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev)
        self.observation_spec = Composite(
            {
                K.OBSERVATION: Unbounded(shape=(*b, obs_dim), dtype=torch.float32, device=dev),
                K.POSITION: Unbounded(shape=(*b, 2), dtype=torch.float32, device=dev),
                K.SPEED: Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev),
                K.TRAFFIC_POSITION: Unbounded(shape=(*b, m, 2), dtype=torch.float32, device=dev),
                K.TRAFFIC_MASK: Categorical(2, shape=(*b, m), dtype=torch.bool, device=dev),
                K.COLLISION: flag.clone(),
            },
            shape=b,
            device=dev,
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*b, 1), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(
            {K.DONE: flag.clone(), K.TERMINATED: flag.clone(), K.TRUNCATED: flag.clone()}, shape=b, device=dev
        )

    def _init_state(self) -> None:
        n, m = self._num, self.traffic.cars
        self._ego_ids = [f"ego{k}" for k in range(n)]
        self._ego_present = np.zeros(n, dtype=bool)
        self._ego_centre = np.tile([self.start_x, self.lane_y], (n, 1))
        self._ego_speed = np.full(n, self.initial_speed)
        self._steps = np.zeros(n, dtype=np.int64)
        self._episodes = np.zeros(n, dtype=np.int64)
        self._collided = np.zeros(n, dtype=bool)
        self._car_centre = np.zeros((n, m, 2))
        self._car_heading = np.zeros((n, m, 2))
        self._car_speed_now = np.zeros((n, m))
        self._car_present = np.zeros((n, m), dtype=bool)
        self._car_ids: list[list[str]] = [[] for _ in range(n)]
        self._car_slot: dict[str, tuple[int, int]] = {}
        self._car_index_cache: tuple[list[str], np.ndarray, np.ndarray] | None = None

    def _set_seed(self, seed: int | None) -> None:
        check_seed("seed", seed)
        children = np.random.SeedSequence(seed).spawn(self._num)
        self._rngs = [np.random.default_rng(c) for c in children]

    # -- SUMO lifecycle -----------------------------------------------------------------------------------
    def _describe(self) -> str:
        if not self.started:
            return "simulation not running"
        import libsumo

        try:
            time = f"{libsumo.simulation.getTime():.1f} s"
            vehicles = libsumo.vehicle.getIDCount()
        except Exception:
            time, vehicles = "unknown", "unknown"
        steps = self._steps
        return (
            f"simulation time {time}, {self._num} intersections, episode steps {int(steps.min())}-{int(steps.max())}"
            f" of {self.max_steps}, {vehicles} vehicles, {int(self._ego_present.sum())} egos on the road"
        )

    def _start(self) -> None:
        if self.started:
            return
        self._tmp_dir = Path(tempfile.mkdtemp(prefix="torchrl_htse_intersection_"))
        net_xml, routes_xml, offsets = self.template.tile(self._num)
        net_path, route_path = self._tmp_dir / "tiled.net.xml", self._tmp_dir / "tiled.rou.xml"
        net_path.write_text(net_xml)
        route_path.write_text(routes_xml)
        self._offsets = offsets + self.template.centre
        args = [
            "-n", str(net_path), "-r", str(route_path),
            "--step-length", repr(self.step_length),
            "--collision.action", "warn",
            "--collision.check-junctions", "true",
            "--collision.mingap-factor", "0",
            "--time-to-teleport", "-1",
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--xml-validation", "never",
            "--seed", "0",
        ]  # fmt: skip
        owner = (
            f"IntersectionEnv(num_envs={tuple(self.batch_size) if len(self.batch_size) > 1 else self._num})"
        )
        self._session = SumoSession(args, self._describe, owner=owner)
        self._init_state()
        try:
            self._session.start()
        except BaseException:
            self._release()
            raise
        # open while SUMO runs, as TorchRL's batched envs are: a collector's shutdown then closes it
        self.is_closed = False

    def _release(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None
        if self._tmp_dir is not None:
            shutil.rmtree(self._tmp_dir, ignore_errors=True)
            self._tmp_dir = None
        self._init_state()

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Release SUMO (always, even after a SUMO error) and close the env. A later reset starts SUMO again."""
        self._closed = True
        self._release()
        super().close(raise_if_closed=raise_if_closed)

    # -- reset --------------------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        fresh = not self.started
        self._closed = False
        self._start()
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or fresh:  # a fresh simulation has no vehicles yet: every copy needs its reset
            copies = range(self._num)
        else:
            copies = np.flatnonzero(mask.reshape(self._num).cpu().numpy()).tolist()
        with self._session.calls(f"resetting copies {_short_list(copies)}") as ls:
            for k in copies:
                self._reset_copy(ls, k)
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {**self._outputs(), K.DONE: zeros, K.TERMINATED: zeros.clone(), K.TRUNCATED: zeros.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset_copy(self, ls, k: int) -> None:
        vehicle = ls.vehicle
        for vid in self._car_ids[k]:
            if self._car_slot.pop(vid, None) is not None:
                vehicle.remove(vid)
        self._car_index_cache = None
        self._episodes[k] += 1
        ego_lane = self._lanes[EGO_ROUTE]
        front = self.start_x + self.ego_type.length / 2 - ego_lane.start[0]
        ego = self._ego_ids[k]
        if not self._ego_present[k]:
            ego = self._ego_ids[k] = f"ego{k}.{self._episodes[k]}"
            vehicle.add(
                ego, copy_name(k, EGO_ROUTE), EGO_TYPE, depart="now", departSpeed=repr(self.initial_speed)
            )
            vehicle.moveTo(ego, copy_name(k, ROUTE_START_LANES[EGO_ROUTE]), front)
            vehicle.setSpeedMode(ego, 0)
            self._ego_present[k] = True
        else:
            vehicle.moveTo(ego, copy_name(k, ROUTE_START_LANES[EGO_ROUTE]), front)
            vehicle.setPreviousSpeed(ego, self.initial_speed)
        vehicle.setSpeed(ego, self.initial_speed)
        self._ego_centre[k] = (self.start_x, self.lane_y)
        self._ego_speed[k] = self.initial_speed
        self._collided[k] = False
        self._steps[k] = 0

        arrivals, southbound = self.traffic.sample(self._rngs[k])
        ids = []
        for j, (arrival, south) in enumerate(zip(arrivals.tolist(), southbound.tolist())):
            route = SOUTH_ROUTE if south else NORTH_ROUTE
            lane = self._lanes[route]
            lane_pos = self._front_at_crossing(lane) - self._car_speed * arrival
            vid = f"car{k}.{self._episodes[k]}.{j}"
            vehicle.add(vid, copy_name(k, route), CAR_TYPE, depart="now", departSpeed=repr(self._car_speed))
            vehicle.moveTo(vid, copy_name(k, ROUTE_START_LANES[route]), lane_pos)
            ids.append(vid)
            self._car_slot[vid] = (k, j)
            self._car_centre[k, j] = lane.point(lane_pos - self.car_type.length / 2)
            self._car_heading[k, j] = lane.direction
            self._car_speed_now[k, j] = self._car_speed
            self._car_present[k, j] = True
        self._car_ids[k] = ids

    # -- step ---------------------------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.started:
            if getattr(self, "_closed", False):
                raise RuntimeError(
                    "IntersectionEnv.step: the environment is closed (its SUMO simulation released)"
                )
            raise RuntimeError(
                "IntersectionEnv.step was called before reset(); SUMO starts at the first reset"
            )
        action = tensordict.get(K.ACTION)
        if action.shape != (*self.batch_size, 1):
            raise ValueError(f"action must have shape {(*self.batch_size, 1)}, got {tuple(action.shape)}")
        a = action.detach().reshape(self._num).cpu().double().numpy()
        if not np.isfinite(a).all():
            raise ValueError(
                f"action must be finite, got non-finite values in copies {np.flatnonzero(~np.isfinite(a)).tolist()}"
            )
        a = a.clip(-1.0, 1.0)
        accel = np.where(a >= 0, a * self.ego_type.accel, a * self.ego_type.decel)
        reward = np.zeros(self._num)
        terminated = np.zeros(self._num, dtype=bool)
        collided = np.zeros(self._num, dtype=bool)
        final = None  # with frame_skip > 1: each copy's state at the SUMO step that ended its episode
        for _ in range(self.frame_skip):
            self._advance(accel)
            live = ~terminated
            distance2 = np.square(self._ego_centre - self.goal).sum(-1) / self.distance_scale**2
            reward += np.where(live, -distance2 + self.collision_reward * self._collided, 0.0)
            collided |= live & self._collided
            terminated |= live & (self._collided | (self._ego_centre[:, 0] >= self.goal_x))
            if self.frame_skip > 1:
                if final is None:
                    final = {name: getattr(self, name).copy() for name in _REPORTED_STATE}
                else:
                    for name in _REPORTED_STATE:
                        final[name][live] = getattr(self, name)[live]
        if final is not None:
            for name in _REPORTED_STATE:
                getattr(self, name)[...] = final[name]
        self._collided[:] = collided
        self._steps += 1
        truncated = (self._steps >= self.max_steps) & ~terminated
        term_t, trunc_t = self._tensor(terminated, 1), self._tensor(truncated, 1)
        return TensorDict(
            {
                **self._outputs(),
                K.REWARD: self._tensor(reward.astype(np.float32), 1),
                K.DONE: term_t | trunc_t,
                K.TERMINATED: term_t,
                K.TRUNCATED: trunc_t,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _advance(self, accel: np.ndarray) -> None:
        """One SUMO step: set the egos' speeds from ``accel`` (m/s^2), step, read every vehicle back."""
        target = np.clip(self._ego_speed + accel * self.step_length, 0.0, self.ego_type.max_speed)
        half_ego, half_car = self.ego_type.length / 2, self.car_type.length / 2
        with self._session.calls("stepping") as ls:
            vehicle = ls.vehicle
            set_speed, get_position, get_speed = vehicle.setSpeed, vehicle.getPosition, vehicle.getSpeed
            ego_index = np.flatnonzero(self._ego_present)
            for ego, speed in zip([self._ego_ids[k] for k in ego_index], target[ego_index].tolist()):
                set_speed(ego, speed)
            ls.simulationStep()
            colliding = set(ls.simulation.getCollidingVehiclesIDList())
            self._forget_arrived(ls.simulation.getArrivedIDList())
            ego_index = np.flatnonzero(self._ego_present)
            egos = [self._ego_ids[k] for k in ego_index]
            self._collided[:] = False
            if egos:
                xy = np.array([get_position(ego) for ego in egos])
                self._ego_centre[ego_index] = xy - self._offsets[ego_index] - (half_ego, 0.0)
                self._ego_speed[ego_index] = [get_speed(ego) for ego in egos]
                self._collided[ego_index] = [ego in colliding for ego in egos]
            cars, ks, js = self._car_index()
            if cars:
                xy = np.array([get_position(car) for car in cars])
                self._car_centre[ks, js] = xy - self._offsets[ks] - half_car * self._car_heading[ks, js]
                self._car_speed_now[ks, js] = [get_speed(car) for car in cars]

    def _forget_arrived(self, arrived: Sequence[str]) -> None:
        """Mark vehicles that reached the end of their route (and left SUMO) as gone."""
        for vid in arrived:
            slot = self._car_slot.pop(vid, None)
            if slot is not None:
                self._car_present[slot] = False
                self._car_index_cache = None
            elif vid.startswith("ego"):
                k = int(vid[3:].split(".")[0])
                if self._ego_ids[k] == vid:
                    self._ego_present[k] = False

    def _car_index(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Ids of the crossing cars on the road and their (copy, slot) indices, cached until cars come or go."""
        if self._car_index_cache is None:
            cars = list(self._car_slot)
            kj = np.array(list(self._car_slot.values()), dtype=np.int64).reshape(-1, 2)
            self._car_index_cache = (cars, kj[:, 0], kj[:, 1])
        return self._car_index_cache

    # -- outputs ------------------------------------------------------------------------------------------
    def _tensor(self, array: np.ndarray, *trailing: int) -> torch.Tensor:
        out = torch.from_numpy(np.ascontiguousarray(array)).view(*self.batch_size, *trailing)
        return out if self.device == torch.device("cpu") else out.to(self.device)

    def _outputs(self) -> dict[str, torch.Tensor]:
        n, m, kk = self._num, self.traffic.cars, self.observed_cars
        scale, vmax = self.position_scale, self.ego_type.max_speed
        obs = np.zeros((n, len(EGO_FIELDS) + len(CAR_FIELDS) * kk), dtype=np.float32)
        obs[:, 0:2] = self._ego_centre / scale
        obs[:, 2] = self._ego_speed / vmax
        if kk and m:
            distance = np.linalg.norm(self._car_centre - self._ego_centre[:, None], axis=-1)
            distance = np.where(self._car_present, distance, np.inf)
            order = np.argsort(distance, axis=-1, kind="stable")[:, :kk]
            rows = np.arange(n)[:, None]
            cars = np.zeros((n, kk, len(CAR_FIELDS)), dtype=np.float32)
            take = min(kk, m)
            idx = order[:, :take]
            present = self._car_present[rows, idx]
            cars[:, :take, 0:2] = self._car_centre[rows, idx] / scale
            cars[:, :take, 2:4] = (
                self._car_heading[rows, idx] * (self._car_speed_now[rows, idx] / vmax)[..., None]
            )
            cars[:, :take, 4] = 1.0
            cars[:, :take] *= present[..., None]
            obs[:, len(EGO_FIELDS) :] = cars.reshape(n, -1)
        return {
            K.OBSERVATION: self._tensor(obs, obs.shape[-1]),
            K.POSITION: self._tensor(self._ego_centre.astype(np.float32), 2),
            K.SPEED: self._tensor(self._ego_speed.astype(np.float32), 1),
            K.TRAFFIC_POSITION: self._tensor(self._car_centre.astype(np.float32), m, 2),
            K.TRAFFIC_MASK: self._tensor(self._car_present.copy(), m),
            K.COLLISION: self._tensor(self._collided.copy(), 1),
        }


#: State arrays reported in the outputs (frozen at the SUMO step that ends an episode, see frame_skip).
_REPORTED_STATE = ("_ego_centre", "_ego_speed", "_car_centre", "_car_present", "_car_speed_now")


def _short_list(items: Sequence[int], limit: int = 8) -> str:
    items = list(items)
    text = ", ".join(str(i) for i in items[:limit])
    return (
        f"[{text}{', ...' if len(items) > limit else ''}] ({len(items)} of them)"
        if len(items) > limit
        else f"[{text}]"
    )
