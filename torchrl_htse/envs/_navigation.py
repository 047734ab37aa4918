"""The batched TorchRL environment shared by POINT and MAZE."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_htse._validation import check_batch_shape, check_seed

from .. import _keys as K
from ._layout import NavigationLayout
from ._simulator import PointMassSimulator

#: Layout of the observation vector.
OBSERVATION_FIELDS: tuple[str, ...] = ("x", "y", "z", "vx", "vy", "vz")


class NavigationEnv(EnvBase):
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
        batch_size = check_batch_shape("num_envs", num_envs)
        if torch.device(device).type != "cpu":
            raise ValueError(
                f"device must be 'cpu': the point-mass physics runs in MuJoCo on the CPU (move the batch to "
                f"{device!r} after the env, e.g. with a DeviceCastTransform), got {device!r}"
            )
        check_seed("seed", seed)
        super().__init__(device=device, batch_size=batch_size)
        self.layout = layout
        self.terminate_on_goal = bool(terminate_on_goal)
        self._num = math.prod(batch_size)
        self.simulator = PointMassSimulator(
            layout, self._num, frame_skip=frame_skip, max_speed=max_speed, reward=reward, nthread=nthread
        )
        self._make_specs()
        self._was_reset = False  # stepping before the first reset would start from MuJoCo's default state
        self._closed = False
        if seed is None:
            seed = int(torch.randint(0, 2**31 - 1, ()).item())
        self.set_seed(seed)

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
        flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            {K.DONE: flag, K.TERMINATED: flag.clone(), K.TRUNCATED: flag.clone()}, shape=b, device=self.device
        )

    # -- conversion between the simulator's flat numpy arrays and batched tensors --------------------
    def _tensor(self, array: np.ndarray, *trailing: int) -> torch.Tensor:
        out = torch.from_numpy(array).view(*self.batch_size, *trailing)
        return out if self.device == torch.device("cpu") else out.to(self.device)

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
        mask = None
        if tensordict is not None:
            mask = tensordict.get("_reset", None)
        if mask is None:
            flat_mask = np.ones(self._num, dtype=bool)
        else:
            flat_mask = mask.reshape(self._num).cpu().numpy()
        self.simulator.reset(flat_mask, self._rng)
        self._was_reset = True
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {**self._observation(), K.DONE: zeros, K.TERMINATED: zeros.clone(), K.TRUNCATED: zeros.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._closed:
            raise RuntimeError(f"{type(self).__name__}.step: the environment is closed; make a new one")
        if not self._was_reset:
            raise RuntimeError(
                f"{type(self).__name__}.step was called before reset(): call env.reset() first"
            )
        action = tensordict.get(K.ACTION)
        if action.shape != (*self.batch_size, 2):
            raise ValueError(f"action must have shape {(*self.batch_size, 2)}, got {tuple(action.shape)}")
        actions = action.detach().reshape(self._num, 2).cpu().numpy()
        if not np.isfinite(actions).all():  # MuJoCo would zero both controls with only a warning
            bad = np.flatnonzero(~np.isfinite(actions).all(-1))
            raise ValueError(
                f"action must be finite; got NaN or inf in {len(bad)} of {self._num} envs (flat indices "
                f"{bad[:8].tolist()}): a policy with non-finite weights or inputs?"
            )
        sim = self.simulator
        sim.step(actions)
        reward = sim.reward().astype(np.float32)
        terminated = sim.reached_goal() if self.terminate_on_goal else np.zeros(self._num, dtype=bool)
        truncated = sim.truncated() & ~terminated
        terminated_t = self._tensor(terminated, 1)
        truncated_t = self._tensor(truncated, 1)
        return TensorDict(
            {
                **self._observation(),
                K.REWARD: self._tensor(reward, 1),
                K.DONE: terminated_t | truncated_t,
                K.TERMINATED: terminated_t,
                K.TRUNCATED: truncated_t,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def simulation_state(self) -> dict:
        """Everything that decides what the next steps and resets give: physics, step counts, start generator.

        With :meth:`load_simulation_state` it lets a checkpoint continue a batch mid-episode exactly.

        Examples:
            >>> from torchrl_htse.envs import PointEnv
            >>> env = PointEnv(3, seed=0)
            >>> td = env.reset().set("action", torch.full((3, 2), 0.5))
            >>> saved = env.simulation_state()
            >>> first = env.step(td.clone())["next", "position"]
            >>> env.load_simulation_state(saved)
            >>> torch.equal(env.step(td.clone())["next", "position"], first)
            True
        """
        return {**self.simulator.get_state(), "start_generator": self._rng.bit_generator.state}

    def load_simulation_state(self, state: dict) -> None:
        """Restore what :meth:`simulation_state` returned."""
        self.simulator.set_state(state)
        self._rng.bit_generator.state = state["start_generator"]
        self._was_reset = True  # the batch goes on mid-episode

    def _set_seed(self, seed: int | None) -> None:
        check_seed("seed", seed)
        self._rng = np.random.default_rng(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._closed = True
        if getattr(self, "simulator", None) is not None:
            self.simulator.close()
        super().close(raise_if_closed=raise_if_closed)
