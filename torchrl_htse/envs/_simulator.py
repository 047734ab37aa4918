"""Batched point-mass physics: the one source of truth for the dynamics of POINT and MAZE.

All copies of the task are advanced by a single native :func:`mujoco.rollout` call per environment
step (:class:`~torchrl_htse.envs.BatchedRollout`). Both the TorchRL environment (:class:`~torchrl_htse.envs.NavigationEnv`) and the gymnasium
environment (:class:`~torchrl_htse.envs.NavigationGymEnv`) step through this class.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ._layout import NavigationLayout
from ._mjcf import TIMESTEP, navigation_model
from ._rollout import BatchedRollout

RewardKind = Literal["squared_distance", "distance"]
REWARD_KINDS: tuple[str, ...] = ("squared_distance", "distance")


def navigation_reward(position: np.ndarray, goal: np.ndarray, kind: str = "squared_distance") -> np.ndarray:
    """Per-step reward of POINT and MAZE: minus the (squared) distance to the goal.

    The paper's reward is ``r_t = -(x_t - x_goal)^2 - (y_t - y_goal)^2`` (``kind="squared_distance"``,
    the default); ``kind="distance"`` gives minus the plain Euclidean distance.

    Examples:
        >>> navigation_reward(np.array([[0.0, 0.0]]), np.array([3.0, 4.0]))
        array([-25.])
        >>> navigation_reward(np.array([[0.0, 0.0]]), np.array([3.0, 4.0]), kind="distance")
        array([-5.])
    """
    sq = np.square(position - goal).sum(-1)
    if kind == "squared_distance":
        return -sq
    if kind == "distance":
        return -np.sqrt(sq)
    raise ValueError(f"reward must be one of {REWARD_KINDS}, got {kind!r}")


class PointMassSimulator:
    """``num_envs`` point masses in one layout, stepped together.

    The action is the position increment per step along x and y, in ``[-1, 1]^2`` as a fraction of
    ``max_speed * dt``; velocity servos realise it, so walls stop the agent physically. Positions,
    velocities and step counters are kept as numpy arrays of shape ``[num_envs, ...]``.

    Args:
        layout: the task layout.
        num_envs: number of independent copies.
        frame_skip: physics steps per environment step (``dt = frame_skip * 0.025`` s).
        max_speed: speed (m/s) commanded by an action of norm 1 along an axis.
        reward: ``"squared_distance"`` (paper, default) or ``"distance"``.
        nthread: threads of the native rollout; ``None``: one below 256 copies, else the usable cores.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> sim = PointMassSimulator(POINT_LAYOUT, num_envs=4)
        >>> sim.reset(np.ones(4, bool), np.random.default_rng(0))
        >>> sim.step(np.ones((4, 2)))
        >>> sim.position.shape, bool((sim.velocity[:, 0] > 0).all())
        ((4, 2), True)
    """

    def __init__(
        self,
        layout: NavigationLayout,
        num_envs: int,
        *,
        frame_skip: int = 2,
        max_speed: float = 1.0,
        reward: str = "squared_distance",
        nthread: int | None = None,
    ) -> None:
        if not max_speed > 0:
            raise ValueError(f"max_speed must be > 0, got {max_speed!r}")
        if reward not in REWARD_KINDS:
            raise ValueError(f"reward must be one of {REWARD_KINDS}, got {reward!r}")
        self.layout = layout
        self.num_envs = num_envs
        self.frame_skip = frame_skip
        self.max_speed = float(max_speed)
        self.reward_kind = reward
        self.model = navigation_model(layout, max_speed)
        # checks num_envs, frame_skip and nthread
        self.physics = BatchedRollout(self.model, num_envs, frame_skip, nthread=nthread)
        self.dt = frame_skip * TIMESTEP
        self.nthread = self.physics.nthread
        # full-physics state layout: time, qpos (2), qvel (2), act, ... (no actuator state here)
        self._state = self.physics.state
        self.goal = np.asarray(layout.goal, dtype=np.float64)
        self.steps = np.zeros(num_envs, dtype=np.int64)

    @property
    def position(self) -> np.ndarray:
        """Agent positions ``[num_envs, 2]`` (a view: copy before keeping it)."""
        return self._state[:, 1:3]

    @property
    def velocity(self) -> np.ndarray:
        """Agent velocities ``[num_envs, 2]`` (a view: copy before keeping it)."""
        return self._state[:, 3:5]

    def reset(self, mask: np.ndarray, rng: np.random.Generator) -> None:
        """Put the copies selected by the boolean ``mask [num_envs]`` at random starts, at rest."""
        n = int(mask.sum())
        if n == 0:
            return
        start = rng.uniform(self.layout.start_low, self.layout.start_high, size=(n, 2))
        fresh = np.tile(self.physics.initial_state, (n, 1))
        fresh[:, 1:3] = start
        self._state[mask] = fresh
        self.steps[mask] = 0

    def step(self, action: np.ndarray) -> None:
        """Advance every copy by one environment step under ``action [num_envs, 2]`` in ``[-1, 1]``."""
        np.multiply(np.clip(action, -1.0, 1.0)[:, None, :], self.max_speed, out=self.physics.control)
        self.physics.advance()
        self.steps += 1

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the physics state of every copy and its step count, for checkpoints."""
        return {"physics": self._state.copy(), "steps": self.steps.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`get_state` returned (same number of copies)."""
        physics, steps = np.asarray(state["physics"]), np.asarray(state["steps"])
        if physics.shape != self._state.shape or steps.shape != self.steps.shape:
            raise ValueError(
                f"state holds {physics.shape[0]} copies of shape {physics.shape[1:]}, the simulator "
                f"{self._state.shape[0]} of shape {self._state.shape[1:]}"
            )
        self._state[:] = physics
        self.steps[:] = steps

    def reward(self) -> np.ndarray:
        """Reward of the current positions, ``[num_envs]`` (see :func:`navigation_reward`)."""
        return navigation_reward(self.position, self.goal, self.reward_kind)

    def reached_goal(self) -> np.ndarray:
        """Whether each copy is within ``goal_radius`` of the goal, ``[num_envs]``."""
        return np.square(self.position - self.goal).sum(-1) < self.layout.goal_radius**2

    def truncated(self) -> np.ndarray:
        """Whether each copy has used up its ``max_steps``, ``[num_envs]``."""
        return self.steps >= self.layout.max_steps

    def close(self) -> None:
        """Release the native thread pool."""
        self.physics.close()
