"""The batched TorchRL environment of the locomotion tasks (ant_omni, walker2d_uni, halfcheetah_uni, antmaze)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded

from .. import _keys as K
from ._antmaze import ANTMAZE_CELL, ANTMAZE_LAYOUT
from ._batched_env import BatchedMujocoEnv
from ._layout import NavigationLayout
from ._locomotion import ANT, HALFCHEETAH, WALKER2D, LocomotionSimulator, Robot

#: What a locomotion task's reward is: ``survive`` (healthy reward minus control cost, no forward term: the
#: omni-directional tasks), ``forward`` (forward velocity + healthy reward - control cost: the uni-directional
#: ones) or ``goal_distance`` (minus the torso's distance to the layout's goal).
RewardTerms = Literal["survive", "forward", "goal_distance"]
#: What a locomotion task's behaviour (the ``position`` entry) is: ``xy`` the torso's x and y, ``feet`` the
#: share of the episode's steps each foot touched the ground so far (its last value is the descriptor).
Behaviour = Literal["xy", "feet"]


@dataclass(frozen=True)
class LocomotionSpec:
    """What makes one locomotion task: the robot, the reward, the behaviour, the episode and the maze.

    Args:
        name: the task's name.
        robot: the :class:`~torchrl_htse.envs.Robot`.
        max_steps: episode length (steps) before truncation.
        reward: see :data:`RewardTerms`.
        behaviour: see :data:`Behaviour`.
        terminate_when_unhealthy: end the episode when the robot falls (gymnasium's healthy test).
        layout: walls, start and goal of a maze (its walls are ``layout.boundary_walls(cell / 2)`` and
            ``layout.walls``); reaching the goal ends the episode. None: an open floor.
        observe_xy: the observation starts with the torso's x and y (a maze, where the agent must know where
            it is); else they are left out as gymnasium does.
    """

    name: str
    robot: Robot
    max_steps: int
    reward: RewardTerms
    behaviour: Behaviour
    terminate_when_unhealthy: bool = True
    layout: NavigationLayout | None = None
    observe_xy: bool = False

    def __post_init__(self) -> None:
        if self.reward not in ("survive", "forward", "goal_distance"):
            raise ValueError(f"reward must be 'survive', 'forward' or 'goal_distance', got {self.reward!r}")
        if self.behaviour not in ("xy", "feet"):
            raise ValueError(f"behaviour must be 'xy' or 'feet', got {self.behaviour!r}")
        if self.reward == "goal_distance" and self.layout is None:
            raise ValueError("reward='goal_distance' needs a layout with a goal")
        if self.robot.planar and (self.behaviour == "xy" or self.layout is not None or self.observe_xy):
            raise ValueError(f"the planar robot {self.robot.name!r} has no torso y: behaviour must be 'feet'")

    def behaviour_size(self) -> int:
        """Size of the behaviour entry: 2 for ``xy``, one per foot for ``feet``."""
        return 2 if self.behaviour == "xy" else len(self.robot.feet)


#: QDax's ant_omni: Ant, the torso's final (x, y) as descriptor, reward without the forward term.
ANT_OMNI = LocomotionSpec(name="ant_omni", robot=ANT, max_steps=250, reward="survive", behaviour="xy")
#: QDax's walker2d_uni: Walker2d, the feet's contact shares as descriptor, forward reward.
WALKER2D_UNI = LocomotionSpec(
    name="walker2d_uni", robot=WALKER2D, max_steps=250, reward="forward", behaviour="feet"
)
#: QDax's halfcheetah_uni: HalfCheetah (which never falls), the feet's contact shares, forward reward.
HALFCHEETAH_UNI = LocomotionSpec(
    name="halfcheetah_uni",
    robot=HALFCHEETAH,
    max_steps=250,
    reward="forward",
    behaviour="feet",
    terminate_when_unhealthy=False,
)
#: gymnasium-robotics' AntMaze_UMaze with a fixed start and goal, minus the distance to the goal as reward.
ANTMAZE = LocomotionSpec(
    name="antmaze",
    robot=ANT,
    max_steps=ANTMAZE_LAYOUT.max_steps,
    reward="goal_distance",
    behaviour="xy",
    terminate_when_unhealthy=False,  # as in gymnasium-robotics: a fallen ant goes on until the episode ends
    layout=ANTMAZE_LAYOUT,
    observe_xy=True,
)
#: The locomotion tasks by name.
LOCOMOTION_SPECS: dict[str, LocomotionSpec] = {
    spec.name: spec for spec in (ANT_OMNI, WALKER2D_UNI, HALFCHEETAH_UNI, ANTMAZE)
}


class LocomotionEnv(BatchedMujocoEnv):
    """A batch of one locomotion task, all copies stepped by one native ``mujoco.rollout`` call per step.

    * observation ``[..., obs]``: gymnasium's (``qpos`` without the torso's x, y (Ant) or x (planar robots),
      then ``qvel``), with the torso's x and y first where ``spec.observe_xy``;
    * action ``[..., nu]`` in ``[-1, 1]``: the motor commands;
    * reward ``[..., 1]``: see :class:`LocomotionSpec`;
    * ``position`` ``[..., 2 or feet]``: the behaviour (:data:`Behaviour`), written at reset and every step;
    * terminated when the robot falls (``terminate_when_unhealthy``) or reaches a maze's goal, truncated
      after ``spec.max_steps``.

    Args:
        spec: the task (:data:`LOCOMOTION_SPECS`).
        num_envs: number of copies, an int or a batch shape such as ``(agents, envs_per_agent)``.

    Keyword Args:
        seed: seed of the reset noise (without one, drawn from torch's global RNG).
        nthread: threads of the native rollout (``None``: one below 256 copies, else the usable cores).
        device: device of the output tensors; the physics runs on the CPU.

    Examples:
        >>> env = LocomotionEnv(ANT_OMNI, (2, 3), seed=0)
        >>> td = env.rollout(5)
        >>> td["observation"].shape, td["next", "position"].shape, td["next", "reward"].shape
        (torch.Size([2, 3, 5, 27]), torch.Size([2, 3, 5, 2]), torch.Size([2, 3, 5, 1]))
    """

    def __init__(
        self,
        spec: LocomotionSpec,
        num_envs: int | Sequence[int] = 1,
        *,
        seed: int | None = None,
        nthread: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if not isinstance(spec, LocomotionSpec):
            raise ValueError(f"spec must be a LocomotionSpec, got {type(spec).__name__}")
        super().__init__(num_envs, seed=seed, device=device)
        self.task_spec = spec
        walls = ()
        if spec.layout is not None:
            walls = spec.layout.boundary_walls(ANTMAZE_CELL / 2) + spec.layout.walls
        self.simulator = LocomotionSimulator(spec.robot, self._num, walls=walls, nthread=nthread)
        self._observation_size = self.simulator.observation().shape[-1] + (2 if spec.observe_xy else 0)
        self._make_specs()
        self._start(seed)

    @property
    def max_steps(self) -> int:
        """Episode length (steps) before truncation."""
        return self.task_spec.max_steps

    def _make_specs(self) -> None:
        b, nu = self.batch_size, self.simulator.action_size
        self.observation_spec = Composite(
            {
                K.OBSERVATION: Unbounded(
                    shape=(*b, self._observation_size), dtype=torch.float32, device=self.device
                ),
                K.POSITION: Unbounded(
                    shape=(*b, self.task_spec.behaviour_size()), dtype=torch.float32, device=self.device
                ),
            },
            shape=b,
            device=self.device,
        )
        self.action_spec = Bounded(
            low=-1.0, high=1.0, shape=(*b, nu), dtype=torch.float32, device=self.device
        )
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=torch.float32, device=self.device)
        self._set_done_spec()

    def _observation(self) -> dict[str, torch.Tensor]:
        sim, spec = self.simulator, self.task_spec
        obs = sim.observation()
        if spec.observe_xy:
            obs = np.concatenate([sim.qpos[:, :2].astype(np.float32), obs], axis=-1)
        behaviour = sim.qpos[:, :2] if spec.behaviour == "xy" else sim.feet_contact_fraction()
        return {
            K.OBSERVATION: self._tensor(obs, self._observation_size),
            K.POSITION: self._tensor(behaviour.astype(np.float32), spec.behaviour_size()),
        }

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        layout = self.task_spec.layout
        start = None if layout is None else (layout.start_low, layout.start_high)
        self.simulator.reset(self._reset_mask(tensordict), self._rng, start=start)
        return self._reset_output(self._observation())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = self._flat_actions(tensordict, self.simulator.action_size).astype(np.float64)
        sim, spec = self.simulator, self.task_spec
        sim.step(actions)
        healthy = sim.healthy()
        terminated = ~healthy if spec.terminate_when_unhealthy else np.zeros(self._num, dtype=bool)
        if spec.reward == "goal_distance":
            distance = np.linalg.norm(sim.qpos[:, :2] - np.asarray(spec.layout.goal), axis=-1)
            reward = -distance
        else:
            reward = healthy * spec.robot.healthy_reward - sim.ctrl_cost(actions)
            if spec.reward == "forward":
                reward = reward + spec.robot.forward_weight * sim.forward_velocity()
        if spec.layout is not None:
            distance = np.linalg.norm(sim.qpos[:, :2] - np.asarray(spec.layout.goal), axis=-1)
            terminated = terminated | (distance < spec.layout.goal_radius)
        # a diverged copy (non-finite physics) ends in every task, with a reward of 0
        terminated = terminated | ~np.isfinite(sim.physics.state).all(-1)
        truncated = (sim.steps >= spec.max_steps) & ~terminated
        reward = np.nan_to_num(reward, nan=0.0, posinf=0.0, neginf=0.0)
        return self._step_output(self._observation(), reward, terminated, truncated)
