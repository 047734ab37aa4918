"""gymnasium environments for a single, unbatched copy of POINT and MAZE.

They step through the same :class:`PointMassSimulator` as the batched TorchRL environments, so the
dynamics, reward and termination have one source of truth.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ._layout import NavigationLayout
from ._navigation import OBSERVATION_FIELDS
from ._simulator import PointMassSimulator

#: gymnasium ids registered by :func:`register_gymnasium_envs`, with the layout each one uses.
GYM_IDS: dict[str, str] = {
    "torchrl_htse/Point-v0": "torchrl_htse.envs._point:POINT_LAYOUT",
    "torchrl_htse/Maze-v0": "torchrl_htse.envs._maze:MAZE_LAYOUT",
}


class NavigationGymEnv(gym.Env):
    """One copy of a navigation task as a ``gymnasium.Env``.

    ``info["position"]`` carries the agent's xy after every reset and step.

    Args:
        layout: the task layout (or ``"module:ATTRIBUTE"`` naming one).

    Keyword Args:
        frame_skip, max_speed, reward, terminate_on_goal: as for :class:`NavigationEnv`.

    Examples:
        >>> import gymnasium as gym
        >>> import torchrl_htse.envs
        >>> env = gym.make("torchrl_htse/Point-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, info["position"].shape
        ((6,), (2,))
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        layout: NavigationLayout | str,
        *,
        frame_skip: int = 2,
        max_speed: float = 1.0,
        reward: str = "squared_distance",
        terminate_on_goal: bool = True,
    ) -> None:
        if isinstance(layout, str):
            module, _, attribute = layout.partition(":")
            layout = getattr(__import__(module, fromlist=[attribute]), attribute)
        self.layout = layout
        self.terminate_on_goal = terminate_on_goal
        self.simulator = PointMassSimulator(
            layout, 1, frame_skip=frame_skip, max_speed=max_speed, reward=reward, nthread=1
        )
        x0, x1, y0, y1 = layout.arena
        v = 10.0 * max_speed  # the servos hold |v| <= max_speed; contacts cannot push it far past that
        self.observation_space = gym.spaces.Box(
            np.array([x0, y0, -1.0, -v, -v, -v], dtype=np.float32),
            np.array([x1, y1, 1.0, v, v, v], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def _obs(self) -> tuple[np.ndarray, dict[str, Any]]:
        obs = np.zeros(len(OBSERVATION_FIELDS), dtype=np.float32)
        obs[0:2] = self.simulator.position[0]
        obs[3:5] = self.simulator.velocity[0]
        return obs, {"position": obs[:2].copy()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.simulator.reset(np.ones(1, dtype=bool), self.np_random)
        return self._obs()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(1, 2)
        sim = self.simulator
        sim.step(action)
        terminated = bool(sim.reached_goal()[0]) if self.terminate_on_goal else False
        truncated = bool(sim.truncated()[0]) and not terminated
        obs, info = self._obs()
        return obs, float(sim.reward()[0]), terminated, truncated, info

    def close(self) -> None:
        self.simulator.close()


def register_gymnasium_envs() -> None:
    """Register :data:`GYM_IDS` with gymnasium (idempotent)."""
    for env_id, layout in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=NavigationGymEnv, kwargs={"layout": layout})
