"""What the library's batched MuJoCo environments share: batch, device and seed checks, masks, outputs, state."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs import EnvBase

from torchrl_htse._validation import check_batch_shape, check_seed

from .. import _keys as K


class BatchedMujocoEnv(EnvBase):
    """Base of :class:`~torchrl_htse.envs.NavigationEnv` and :class:`~torchrl_htse.envs.LocomotionEnv`.

    A subclass builds ``self.simulator`` (an object with ``get_state``, ``set_state`` and ``close`` whose
    arrays hold one row per copy), then calls :meth:`_start` with its seed. This class checks the batch shape,
    the device (the physics runs on the CPU) and the seed, turns the ``_reset`` mask and the actions into flat
    numpy arrays (refusing wrong shapes, NaN and a step before reset), writes the reset and step outputs, and
    snapshots the simulation with the start-noise generator (:meth:`simulation_state`).
    """

    def __init__(
        self, num_envs: int | Sequence[int], *, seed: int | None, device: torch.device | str
    ) -> None:
        batch_size = check_batch_shape("num_envs", num_envs)
        if torch.device(device).type != "cpu":
            raise ValueError(
                f"device must be 'cpu': the physics runs in MuJoCo on the CPU (move the batch to {device!r} after "
                f"the env, e.g. with a DeviceCastTransform), got {device!r}"
            )
        check_seed("seed", seed)
        super().__init__(device=device, batch_size=batch_size)
        self._num = math.prod(batch_size)
        self._was_reset = False  # stepping before the first reset would start from MuJoCo's default state
        self._closed = False

    def _start(self, seed: int | None) -> None:
        """Seed the start-noise generator (from torch's global RNG without a seed)."""
        if seed is None:
            seed = int(torch.randint(0, 2**31 - 1, ()).item())
        self.set_seed(seed)

    def _set_done_spec(self) -> None:
        flag = Categorical(2, shape=(*self.batch_size, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            {K.DONE: flag, K.TERMINATED: flag.clone(), K.TRUNCATED: flag.clone()},
            shape=self.batch_size,
            device=self.device,
        )

    def _tensor(self, array: np.ndarray, *trailing: int) -> torch.Tensor:
        out = torch.from_numpy(np.ascontiguousarray(array)).view(*self.batch_size, *trailing)
        return out if self.device == torch.device("cpu") else out.to(self.device)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray:
        """The flat boolean mask of the copies to reset (all of them without a ``_reset`` entry)."""
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            return np.ones(self._num, dtype=bool)
        return mask.reshape(self._num).cpu().numpy()

    def _reset_output(self, observation: dict[str, torch.Tensor]) -> TensorDictBase:
        self._was_reset = True
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {**observation, K.DONE: zeros, K.TERMINATED: zeros.clone(), K.TRUNCATED: zeros.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _flat_actions(self, tensordict: TensorDictBase, size: int) -> np.ndarray:
        """The actions ``[num_envs, size]`` as numpy (their own dtype), checked for shape and finiteness."""
        if self._closed:
            raise RuntimeError(f"{type(self).__name__}.step: the environment is closed; make a new one")
        if not self._was_reset:
            raise RuntimeError(
                f"{type(self).__name__}.step was called before reset(): call env.reset() first"
            )
        action = tensordict.get(K.ACTION)
        if action.shape != (*self.batch_size, size):
            raise ValueError(f"action must have shape {(*self.batch_size, size)}, got {tuple(action.shape)}")
        actions = action.detach().reshape(self._num, size).cpu().numpy()
        if not np.isfinite(actions).all():  # MuJoCo would zero the controls with only a warning
            bad = np.flatnonzero(~np.isfinite(actions).all(-1))
            raise ValueError(
                f"action must be finite; got NaN or inf in {len(bad)} of {self._num} envs (flat indices "
                f"{bad[:8].tolist()}): a policy with non-finite weights or inputs?"
            )
        return actions

    def _step_output(
        self,
        observation: dict[str, torch.Tensor],
        reward: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> TensorDictBase:
        terminated_t, truncated_t = self._tensor(terminated, 1), self._tensor(truncated, 1)
        return TensorDict(
            {
                **observation,
                K.REWARD: self._tensor(reward.astype(np.float32), 1),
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
