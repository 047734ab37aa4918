"""The batched TorchRL environment shared by POINT and MAZE."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded

from .. import _keys as K
from ._batched_env import BatchedMujocoEnv
from ._layout import NavigationLayout
from ._simulator import PointMassSimulator

#: Layout of the observation vector.
OBSERVATION_FIELDS: tuple[str, ...] = ("x", "y", "z", "vx", "vy", "vz")


class NavigationEnv(BatchedMujocoEnv):
    """Batched point-mass navigation in a :class:`NavigationLayout`, stepped by one native call per step.

    * observation ``[..., 6]`` = ``[x, y, z, vx, vy, vz]`` (the point moves in the plane, so z and vz
      are 0); the walls and the goal are not observed.
    * action ``[..., 2]`` in ``[-1, 1]``: the position increment along x and y, as a fraction of
      ``max_speed * dt`` (velocity servos realise it, so walls stop the agent).
    * reward ``[..., 1]``: minus the squared distance to the goal (paper; ``reward="distance"`` for
      minus the plain distance).
    * ``position`` ``[..., 2]``: the agent's xy, written at reset and every step, so trajectory
      distances and plots need no knowledge of the observation layout.
    * terminated on reaching the goal (``terminate_on_goal``), truncated after ``layout.max_steps``.

    Copies reset independently (``_reset`` masks), and the start positions are drawn from a
    generator seeded by :meth:`set_seed` (or by ``seed``; without one, from torch's global RNG).

    Args:
        layout: the task layout.
        num_envs: number of copies, an int or a batch shape such as ``(agents, envs_per_agent)``.

    Keyword Args:
        frame_skip: physics steps (0.025 s each) per environment step. Default: 2 (dt = 0.05 s).
        max_speed: speed in m/s of a full action along one axis. Default: 1.0.
        reward: ``"squared_distance"`` (default) or ``"distance"``.
        terminate_on_goal: end the episode when the goal is reached. Default: True.
        seed: seed of the start-position generator.
        nthread: threads of the native rollout (``None``: 1 below 256 copies, else all cores).
            Set ``torch.set_num_threads(1)`` in the same process when this is more than 1.
        device: device of the output tensors. Physics runs on the CPU.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> env = NavigationEnv(POINT_LAYOUT, 3, seed=1)
        >>> td = env.reset()
        >>> td["observation"].shape, td["position"].shape
        (torch.Size([3, 6]), torch.Size([3, 2]))
    """

    #: Names of the route classes returned by :meth:`route_class` (set by each task).
    routes: tuple[str, ...] = ()

    def __init__(
        self,
        layout: NavigationLayout,
        num_envs: int | Sequence[int] = 1,
        *,
        frame_skip: int = 2,
        max_speed: float = 1.0,
        reward: str = "squared_distance",
        terminate_on_goal: bool = True,
        seed: int | None = None,
        nthread: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(num_envs, seed=seed, device=device)
        self.layout = layout
        self.terminate_on_goal = bool(terminate_on_goal)
        self.simulator = PointMassSimulator(
            layout, self._num, frame_skip=frame_skip, max_speed=max_speed, reward=reward, nthread=nthread
        )
        self._make_specs()
        self._start(seed)

    @property
    def max_steps(self) -> int:
        """Episode length (steps) before truncation."""
        return self.layout.max_steps

    def route_class(self, positions: torch.Tensor) -> torch.Tensor:
        """Map trajectories ``[..., T, 2]`` to the index of the route they took (see :attr:`routes`)."""
        raise NotImplementedError(
            f"{type(self).__name__} defines no route classes for layout {self.layout.name!r}"
        )

    def _make_specs(self) -> None:
        b = self.batch_size
        self.observation_spec = Composite(
            {
                K.OBSERVATION: Unbounded(
                    shape=(*b, len(OBSERVATION_FIELDS)), dtype=torch.float32, device=self.device
                ),
                K.POSITION: Unbounded(shape=(*b, 2), dtype=torch.float32, device=self.device),
            },
            shape=b,
            device=self.device,
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*b, 2), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=torch.float32, device=self.device)
        self._set_done_spec()

    def _observation(self) -> dict[str, torch.Tensor]:
        sim = self.simulator
        obs = np.zeros((self._num, len(OBSERVATION_FIELDS)), dtype=np.float32)
        obs[:, 0:2] = sim.position
        obs[:, 3:5] = sim.velocity
        return {
            K.OBSERVATION: self._tensor(obs, len(OBSERVATION_FIELDS)),
            K.POSITION: self._tensor(obs[:, :2].copy(), 2),
        }

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        self.simulator.reset(self._reset_mask(tensordict), self._rng)
        return self._reset_output(self._observation())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = self._flat_actions(tensordict, 2)
        sim = self.simulator
        sim.step(actions)
        terminated = sim.reached_goal() if self.terminate_on_goal else np.zeros(self._num, dtype=bool)
        truncated = sim.truncated() & ~terminated
        return self._step_output(self._observation(), sim.reward(), terminated, truncated)
