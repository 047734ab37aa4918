"""Batched MuJoCo locomotion: gymnasium's Ant, Walker2d and HalfCheetah models, stepped many at a time.

The robots are gymnasium's own MJCF files (``gymnasium/envs/mujoco/assets``) with a touch sensor added on
each foot, so that foot contacts come out of the same native :func:`mujoco.rollout` call that steps the
physics. The constants of each :class:`Robot` (frame skip, healthy ranges, reward weights, reset noise) are
gymnasium's v5 ones; :class:`~torchrl_htse.envs.LocomotionEnv` turns them into the QD tasks.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import gymnasium
import mujoco
import numpy as np

from ._layout import Box
from ._rollout import BatchedRollout

#: Folder of gymnasium's MuJoCo models.
GYMNASIUM_ASSETS = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"
#: A foot's touch site is its geom grown by this factor, so that it holds the geom's contact points.
TOUCH_SITE_SCALE = 1.5


@dataclass(frozen=True)
class Robot:
    """One of gymnasium's MuJoCo robots, with the constants of its v5 environment.

    Args:
        name: the robot's name.
        asset: file name of its MJCF model among :data:`GYMNASIUM_ASSETS`.
        frame_skip: physics steps per environment step.
        feet: names of the geoms whose ground contacts are the feet-contact descriptor, in descriptor order.
        observe_from: first ``qpos`` entry in the observation (2 leaves out the torso's x and y, 1 its x).
        height_index: ``qpos`` entry of the torso's height, for the healthy test.
        healthy_height: ``(low, high)`` range of the torso's height while healthy; None: always healthy.
        angle_index: ``qpos`` entry of the torso's pitch (planar robots), for the healthy test.
        healthy_angle: ``(low, high)`` range of that angle while healthy; None: not tested.
        healthy_reward: reward of every healthy step.
        forward_weight: weight of the forward velocity ``dx / dt`` in the ``forward`` reward.
        ctrl_cost_weight: weight of ``|action|^2`` subtracted from the reward.
        qpos_noise: half-width of the uniform noise added to the initial ``qpos``.
        qvel_noise: scale of the noise added to the initial ``qvel``.
        qvel_noise_kind: ``"normal"`` (``qvel_noise * N(0, 1)``) or ``"uniform"`` (``U(-qvel_noise, qvel_noise)``).
        qvel_clip: the observed velocities are clipped to ``[-qvel_clip, qvel_clip]``; None: not clipped.
        planar: the robot moves in the x-z plane (its root is ``rootx, rootz, rooty``), not on a free joint.
    """

    name: str
    asset: str
    frame_skip: int
    feet: tuple[str, ...]
    observe_from: int
    height_index: int
    healthy_height: tuple[float, float] | None
    angle_index: int | None
    healthy_angle: tuple[float, float] | None
    healthy_reward: float
    forward_weight: float
    ctrl_cost_weight: float
    qpos_noise: float
    qvel_noise: float
    qvel_noise_kind: Literal["normal", "uniform"]
    qvel_clip: float | None
    planar: bool


ANT = Robot(
    name="ant",
    asset="ant.xml",
    frame_skip=5,
    feet=("left_ankle_geom", "right_ankle_geom", "third_ankle_geom", "fourth_ankle_geom"),
    observe_from=2,
    height_index=2,
    healthy_height=(0.2, 1.0),
    angle_index=None,
    healthy_angle=None,
    healthy_reward=1.0,
    forward_weight=1.0,
    ctrl_cost_weight=0.5,
    qpos_noise=0.1,
    qvel_noise=0.1,
    qvel_noise_kind="normal",
    qvel_clip=None,
    planar=False,
)

WALKER2D = Robot(
    name="walker2d",
    asset="walker2d_v5.xml",
    frame_skip=4,
    feet=("foot_geom", "foot_left_geom"),
    observe_from=1,
    height_index=1,
    healthy_height=(0.8, 2.0),
    angle_index=2,
    healthy_angle=(-1.0, 1.0),
    healthy_reward=1.0,
    forward_weight=1.0,
    ctrl_cost_weight=1e-3,
    qpos_noise=5e-3,
    qvel_noise=5e-3,
    qvel_noise_kind="uniform",
    qvel_clip=10.0,
    planar=True,
)

HALFCHEETAH = Robot(
    name="halfcheetah",
    asset="half_cheetah.xml",
    frame_skip=5,
    feet=("bfoot", "ffoot"),
    observe_from=1,
    height_index=1,
    healthy_height=None,
    angle_index=None,
    healthy_angle=None,
    healthy_reward=0.0,
    forward_weight=1.0,
    ctrl_cost_weight=0.1,
    qpos_noise=0.1,
    qvel_noise=0.1,
    qvel_noise_kind="normal",
    qvel_clip=None,
    planar=True,
)

#: The robots by name.
ROBOTS: dict[str, Robot] = {robot.name: robot for robot in (ANT, WALKER2D, HALFCHEETAH)}


def robot_model(robot: Robot, walls: Sequence[Box] = (), *, wall_height: float = 1.0) -> mujoco.MjModel:
    """The robot's gymnasium model with a touch sensor on each foot and, optionally, walls on the floor.

    Each foot in :attr:`Robot.feet` gets a site of its geom's shape, :data:`TOUCH_SITE_SCALE` times as thick,
    and a touch sensor on it (the sensor reads the normal force of the contacts inside the site). ``walls``
    are boxes ``wall_height`` high standing on the floor (a maze).

    Examples:
        >>> model = robot_model(ANT)
        >>> model.nsensor, model.nu, model.nq
        (4, 8, 15)
    """
    spec = mujoco.MjSpec.from_file(str(GYMNASIUM_ASSETS / robot.asset))
    for name in robot.feet:
        geom = spec.geom(name)
        if geom is None:
            raise ValueError(f"{robot.asset} has no geom {name!r} (Robot.feet of {robot.name!r})")
        size = np.array(geom.size, dtype=float)
        size[0] *= TOUCH_SITE_SCALE  # the radius of a capsule or sphere
        geom.parent.add_site(
            name=f"{name}_touch",
            type=geom.type,
            size=size,
            pos=geom.pos,
            quat=geom.quat,
            fromto=geom.fromto,
            group=4,  # not drawn by default
        )
        spec.add_sensor(
            name=f"{name}_touch",
            type=mujoco.mjtSensor.mjSENS_TOUCH,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=f"{name}_touch",
        )
    for i, box in enumerate(walls):
        spec.worldbody.add_geom(
            name=f"wall_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[box.hx, box.hy, wall_height / 2],
            pos=[box.x, box.y, wall_height / 2],
            rgba=[0.45, 0.45, 0.5, 1.0],
        )
    with warnings.catch_warnings():  # gymnasium's half_cheetah.xml still sets the deprecated settotalmass
        warnings.filterwarnings("ignore", message=".*settotalmass.*")
        return spec.compile()


class LocomotionSimulator:
    """``num_envs`` copies of a :class:`Robot`, stepped together by one native call per environment step.

    Keeps what the locomotion rewards and descriptors need beside the physics: the torso's x before the
    last step (forward velocity), each copy's step count and the number of steps each foot touched the
    ground (a foot touches at a step when its touch sensor reads a force at the step's last physics step).

    Args:
        robot: the robot.
        num_envs: number of copies.
        walls: boxes on the floor (see :func:`robot_model`).
        nthread: threads of the native rollout; ``None``: one below 256 copies, else the usable cores.

    Examples:
        >>> sim = LocomotionSimulator(ANT, num_envs=3)
        >>> sim.reset(np.ones(3, bool), np.random.default_rng(0))
        >>> sim.step(np.zeros((3, 8)))
        >>> sim.qpos.shape, sim.feet_contacts.shape, sim.steps.tolist()
        ((3, 15), (3, 4), [1, 1, 1])
    """

    def __init__(
        self, robot: Robot, num_envs: int, *, walls: Sequence[Box] = (), nthread: int | None = None
    ) -> None:
        self.robot = robot
        self.model = robot_model(robot, walls)
        self.physics = BatchedRollout(self.model, num_envs, robot.frame_skip, nthread=nthread)
        self.num_envs = num_envs
        self.dt = robot.frame_skip * self.model.opt.timestep
        self.action_size = self.model.nu
        self.init_qpos = self.model.qpos0.copy()
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.feet_contacts = np.zeros((num_envs, len(robot.feet)), dtype=np.int64)
        self.x_before = self.qpos[:, 0].copy()

    @property
    def qpos(self) -> np.ndarray:
        """Joint positions ``[num_envs, nq]`` (a view)."""
        return self.physics.qpos

    @property
    def qvel(self) -> np.ndarray:
        """Joint velocities ``[num_envs, nv]`` (a view)."""
        return self.physics.qvel

    def reset(
        self,
        mask: np.ndarray,
        rng: np.random.Generator,
        start: tuple[tuple[float, float], tuple[float, float]] | None = None,
    ) -> None:
        """Put the copies selected by the boolean ``mask [num_envs]`` at the initial pose plus gymnasium's noise.

        ``start = (low, high)`` moves the torso's x and y to a uniform draw in that box first (free-joint
        robots only).
        """
        n = int(mask.sum())
        if n == 0:
            return
        robot, model = self.robot, self.model
        fresh = np.tile(self.physics.initial_state, (n, 1))
        qpos = self.init_qpos + rng.uniform(-robot.qpos_noise, robot.qpos_noise, size=(n, model.nq))
        if robot.qvel_noise_kind == "normal":
            qvel = robot.qvel_noise * rng.standard_normal((n, model.nv))
        else:
            qvel = rng.uniform(-robot.qvel_noise, robot.qvel_noise, size=(n, model.nv))
        if start is not None:
            if robot.planar:
                raise ValueError(f"start: the planar robot {robot.name!r} has no torso y to place")
            qpos[:, :2] = rng.uniform(start[0], start[1], size=(n, 2))
        fresh[:, 1 : 1 + model.nq] = qpos
        fresh[:, 1 + model.nq : 1 + model.nq + model.nv] = qvel
        self.physics.state[mask] = fresh
        self.steps[mask] = 0
        self.feet_contacts[mask] = 0
        self.x_before[mask] = qpos[:, 0]

    def step(self, action: np.ndarray) -> None:
        """Advance every copy one environment step under ``action [num_envs, nu]``, clipped to ``[-1, 1]``."""
        self.x_before[:] = self.qpos[:, 0]
        self.physics.control[:] = np.clip(action, -1.0, 1.0)[:, None, :]
        self.physics.advance()
        self.steps += 1
        if self.physics.sensordata is not None:
            self.feet_contacts += self.physics.sensordata[:, -1, : len(self.robot.feet)] > 0

    def healthy(self) -> np.ndarray:
        """Whether each copy is healthy: finite state, torso height and pitch in range, ``[num_envs]``."""
        robot, qpos = self.robot, self.qpos
        ok = np.isfinite(self.physics.state).all(-1)
        if robot.healthy_height is not None:
            low, high = robot.healthy_height
            ok &= (qpos[:, robot.height_index] >= low) & (qpos[:, robot.height_index] <= high)
        if robot.healthy_angle is not None and robot.angle_index is not None:
            low, high = robot.healthy_angle
            ok &= (qpos[:, robot.angle_index] > low) & (qpos[:, robot.angle_index] < high)
        return ok

    def forward_velocity(self) -> np.ndarray:
        """The torso's x velocity over the last step, ``(x_after - x_before) / dt``, ``[num_envs]``."""
        return (self.qpos[:, 0] - self.x_before) / self.dt

    def ctrl_cost(self, action: np.ndarray) -> np.ndarray:
        """``ctrl_cost_weight * |action|^2`` of the clipped action, ``[num_envs]``."""
        return self.robot.ctrl_cost_weight * np.square(np.clip(action, -1.0, 1.0)).sum(-1)

    def observation(self) -> np.ndarray:
        """gymnasium's observation: ``qpos[observe_from:]`` and ``qvel`` (clipped where the robot says), float32."""
        qvel = (
            self.qvel
            if self.robot.qvel_clip is None
            else np.clip(self.qvel, -self.robot.qvel_clip, self.robot.qvel_clip)
        )
        return np.concatenate([self.qpos[:, self.robot.observe_from :], qvel], axis=-1).astype(np.float32)

    def feet_contact_fraction(self) -> np.ndarray:
        """Share of the episode's steps each foot touched the ground, ``[num_envs, feet]`` (0 before any step)."""
        return self.feet_contacts / np.maximum(self.steps, 1)[:, None]

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of everything that decides the next steps, for checkpoints."""
        return {
            "physics": self.physics.state.copy(),
            "steps": self.steps.copy(),
            "feet_contacts": self.feet_contacts.copy(),
            "x_before": self.x_before.copy(),
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`get_state` returned (same number of copies)."""
        physics = np.asarray(state["physics"])
        if physics.shape != self.physics.state.shape:
            raise ValueError(
                f"state holds physics of shape {physics.shape}, the simulator {self.physics.state.shape}"
            )
        self.physics.state[:] = physics
        self.steps[:] = state["steps"]
        self.feet_contacts[:] = state["feet_contacts"]
        self.x_before[:] = state["x_before"]

    def close(self) -> None:
        """Release the native thread pool."""
        self.physics.close()
