"""Many copies of one MuJoCo model advanced together by one native :func:`mujoco.rollout` call.

The point-mass tasks (:class:`~torchrl_htse.envs.PointMassSimulator`) and the locomotion tasks
(:class:`~torchrl_htse.envs.LocomotionSimulator`) step through this class: it owns the batched physics
state, the control buffer and the sensor readings, and knows nothing of rewards or episodes.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from torchrl_htse._cores import usable_cores

_FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


def default_nthread(num_envs: int) -> int:
    """Threads for ``mujoco.rollout``: one below 256 copies (threading costs more than it gains), else the
    cores this process may use (:func:`~torchrl_htse._cores.usable_cores`), at most 8."""
    return 1 if num_envs < 256 else max(1, min(usable_cores(), 8))


class BatchedRollout:
    """``num_envs`` copies of ``model``, each advanced ``nstep`` physics steps per :meth:`advance`.

    The full-physics state of every copy is one row of :attr:`state` (MuJoCo's ``mjSTATE_FULLPHYSICS``
    layout: time, ``qpos``, ``qvel``, actuator state, ...); :attr:`qpos` and :attr:`qvel` are views into
    it. Write the controls of the next ``nstep`` steps into :attr:`control` ``[num_envs, nstep, nu]``, then
    call :meth:`advance`. Models with sensors also fill :attr:`sensordata` ``[num_envs, nstep, nsensordata]``
    (the reading at each of the ``nstep`` physics steps).

    Args:
        model: the compiled MuJoCo model every copy runs.
        num_envs: number of copies.
        nstep: physics steps per :meth:`advance` (an environment's frame skip).
        nthread: threads of the native rollout; ``None`` picks :func:`default_nthread`.

    Examples:
        >>> model = mujoco.MjModel.from_xml_string(
        ...     '<mujoco><worldbody><body><joint name="x" type="slide" axis="1 0 0"/><geom size=".1"/></body></worldbody>'
        ...     '<actuator><motor joint="x" gear="1"/></actuator></mujoco>')
        >>> physics = BatchedRollout(model, num_envs=3, nstep=2)
        >>> physics.control[:] = [[[1.0]], [[0.0]], [[-1.0]]]
        >>> physics.advance()
        >>> bool(physics.qvel[0, 0] > 0), float(physics.qvel[1, 0]), bool(physics.qvel[2, 0] < 0)
        (True, 0.0, True)
        >>> physics.close()
    """

    def __init__(
        self, model: mujoco.MjModel, num_envs: int, nstep: int, *, nthread: int | None = None
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if not isinstance(nstep, int) or nstep < 1:
            raise ValueError(f"frame_skip must be a positive int, got {nstep!r}")
        if nthread is not None and (not isinstance(nthread, int) or nthread < 1):
            raise ValueError(f"nthread must be None or a positive int, got {nthread!r}")
        self.model = model
        self.num_envs = num_envs
        self.nstep = nstep
        self.nthread = nthread if nthread is not None else default_nthread(num_envs)
        self._datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self._models = [model] * num_envs  # the unchecked native call takes one model per copy
        self._rollout = mj_rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        nstate = mujoco.mj_stateSize(model, _FULL_PHYSICS)
        self.initial_state = np.empty(nstate)
        mujoco.mj_getState(model, self._datas[0], self.initial_state, _FULL_PHYSICS)
        self.state = np.tile(self.initial_state, (num_envs, 1))
        self._out = np.empty((num_envs, nstep, nstate))
        self.control = np.zeros((num_envs, nstep, model.nu))
        self.sensordata = np.zeros((num_envs, nstep, model.nsensordata)) if model.nsensordata else None
        self.qpos = self.state[:, 1 : 1 + model.nq]
        self.qvel = self.state[:, 1 + model.nq : 1 + model.nq + model.nv]

    def advance(self) -> None:
        """Advance every copy ``nstep`` physics steps under :attr:`control`."""
        self._rollout.rollout(
            self._models,
            self._datas,
            self.state,
            self.control,
            nstep=self.nstep,
            state=self._out,
            sensordata=self.sensordata,
            skip_checks=True,
        )
        self.state[:] = self._out[:, -1]
        self.state[:, 0] = 0.0  # keep simulated time bounded; no task here depends on it

    def close(self) -> None:
        """Release the native thread pool."""
        self._rollout.close()
