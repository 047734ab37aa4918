"""GymTask: any gymnasium id as a :class:`~torchrl_htse.tasks.Task`."""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymEnv,
    RenameTransform,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.gym_like import BaseInfoDictReader

from torchrl_htse._keys import OBSERVATION, POSITION
from torchrl_htse._validation import check_positive_int

from ._task import Task, success_from_key


class InfoFlagReader(BaseInfoDictReader):
    """Reads one boolean entry of gymnasium's ``info`` dict (e.g. ``"success"``) into the tensordict.

    TorchRL's default reader fails on plain Python bools; an entry missing from ``info`` (as at some resets)
    reads as ``False``.

    Examples:
        >>> from tensordict import TensorDict
        >>> reader = InfoFlagReader("is_success")
        >>> reader({"is_success": 1.0}, TensorDict())["is_success"].tolist()
        [True]
    """

    def __init__(self, key: str) -> None:
        self.key = key
        self._spec = Composite({key: Unbounded((1,), dtype=torch.bool)})
        self._misses = 0  # calls in a row whose info lacked the key
        self._warned = False

    def __call__(self, info: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        if self.key in info:
            self._misses = 0
        else:
            self._misses += 1
            if self._misses == 2 and not self._warned:  # a reset may lack it; a reset and a step, a typo?
                self._warned = True
                warnings.warn(
                    f"success_key: {self.key!r} is not in the info of two steps in a row (its keys there: "
                    f"{sorted(info)}); success reads False where it is missing: check --success-key",
                    stacklevel=2,
                )
        tensordict.set(self.key, torch.tensor([bool(info.get(self.key, False))]))
        return tensordict

    def reset(self) -> None:
        pass

    @property
    def info_spec(self) -> Composite:
        return self._spec


def _gym_id_max_steps(env_id: str) -> int | None:
    import gymnasium

    _import_gym_plugins()
    try:
        return gymnasium.spec(env_id).max_episode_steps
    except gymnasium.error.Error as error:
        raise ValueError(f"env: no gymnasium id {env_id!r} ({error})") from None


def _import_gym_plugins() -> None:
    """Registers the ids of gymnasium plugins that are installed (gymnasium-robotics)."""
    try:
        import gymnasium
        import gymnasium_robotics
    except ImportError:
        return
    gymnasium.register_envs(gymnasium_robotics)


@contextlib.contextmanager
def _scratch_tempdir() -> Iterator[None]:
    """Points :mod:`tempfile` at a private folder while a gymnasium env is built, and removes the folder after.

    gymnasium-robotics' mazes (1.4) write each generated model into the system's temporary folder and never
    remove it: one file per env built, thousands over a study. The model is loaded while the env is built,
    so nothing needs the file afterwards.

    Examples:
        >>> import tempfile
        >>> with _scratch_tempdir():
        ...     inside = tempfile.gettempdir()
        >>> import os; os.path.exists(inside), tempfile.gettempdir() != inside
        (False, True)
    """
    scratch = tempfile.mkdtemp(prefix="torchrl_htse_gym_")
    previous = tempfile.tempdir
    tempfile.tempdir = scratch
    try:
        yield
    finally:
        tempfile.tempdir = previous
        shutil.rmtree(scratch, ignore_errors=True)


def make_gym_env(
    env_id: str,
    position_key: str,
    max_steps: int,
    success_key: str | None,
    gym_kwargs: dict[str, Any] | None,
    seed: int | None = None,
) -> EnvBase:
    """One gymnasium env in the layout the library expects: float ``observation``, ``position``, cut at ``max_steps``."""
    _import_gym_plugins()
    try:
        with _scratch_tempdir():  # gymnasium-robotics' mazes leave their model files there
            env = GymEnv(env_id, **(gym_kwargs or {}))
    except TypeError as error:  # gymnasium.make passes the kwargs to the env's constructor
        raise ValueError(f"gym_kwargs: {env_id!r} refuses {gym_kwargs or {}} ({error})") from None
    action_spec = env.action_spec
    if not action_spec.dtype.is_floating_point:
        env.close()
        raise ValueError(
            f"env: {env_id!r} has discrete actions ({type(action_spec).__name__}, {action_spec.dtype}); the "
            "policies here are continuous (a TanhNormal in a box): use an id with a Box action space"
        )
    if success_key is not None:
        env.set_info_dict_reader(InfoFlagReader(success_key))
    obs_keys = [k for k in env.observation_spec.keys(True, True) if k != success_key]
    if position_key not in obs_keys:
        env.close()
        raise ValueError(
            f"position_key must be one of the observation entries of {env_id!r} ({', '.join(map(str, obs_keys))}), "
            f"got {position_key!r}"
        )
    transforms = [RenameTransform([position_key], [POSITION], create_copy=True)]
    if obs_keys != [OBSERVATION]:  # a dict observation: every entry, flattened into one vector
        transforms.append(CatTensors(sorted(obs_keys, key=str), out_key=OBSERVATION, del_keys=True))
    transforms += [DoubleToFloat(), StepCounter(max_steps)]
    out = TransformedEnv(env, Compose(*transforms))
    if seed is not None:
        out.set_seed(seed)
    return out


def serial_batch(
    make_one: Callable[[], EnvBase], batch_shape: tuple[int, ...], seed: int | None = None
) -> EnvBase:
    """A batch of shape ``(B,)`` or ``(N, E)`` of one-env factories, as nested :class:`~torchrl.envs.SerialEnv`.

    It survives partial resets (gymnasium's vector envs through ``GymWrapper`` fail at the first done), and on
    2 cores it steps PointMaze as fast as a flat batch or two worker processes (docs: your own environment).
    For a :attr:`Task.make_env` of any single-env factory.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> serial_batch(partial(GymEnv, "Pendulum-v1"), (2, 3)).batch_size
        torch.Size([2, 3])
    """
    if len(batch_shape) == 1:
        env = SerialEnv(batch_shape[0], make_one)
    elif len(batch_shape) == 2:
        env = SerialEnv(batch_shape[0], partial(SerialEnv, batch_shape[1], make_one))
    else:
        raise ValueError(f"batch_shape must have 1 or 2 dimensions, got {batch_shape!r}")
    if seed is not None:
        env.set_seed(seed)
    return env


def _make_gym_batch(
    env_id: str,
    position_key: str,
    max_steps: int,
    success_key: str | None,
    gym_kwargs_json: str,
    batch_shape: tuple[int, ...],
    seed: int | None = None,
) -> EnvBase:
    one = partial(make_gym_env, env_id, position_key, max_steps, success_key, json.loads(gym_kwargs_json))
    return serial_batch(one, batch_shape, seed)


def GymTask(
    env_id: str,
    *,
    position_key: str = POSITION,
    max_steps: int | None = None,
    success_key: str | None = None,
    gym_kwargs: dict[str, Any] | None = None,
    **fields: Any,
) -> Task:
    """A :class:`~torchrl_htse.tasks.Task` for any gymnasium id.

    Dict observations are flattened into ``observation`` (their entries in name order), the entry
    ``position_key`` is copied to ``position`` (the behaviour trajectories are compared on), episodes are cut
    at ``max_steps`` (default: the id's own limit), and success is the ``info`` entry ``success_key`` when given.
    Batches are :func:`serial_batch` (nested :class:`~torchrl.envs.SerialEnv`).

    Args:
        env_id: a registered gymnasium id (gymnasium-robotics ids are found when it is installed).

    Keyword Args:
        position_key: the observation entry written to ``position``.
        max_steps: episode length; default the id's ``max_episode_steps``.
        success_key: an ``info`` entry that says the episode succeeded (``success``, ``is_success``).
        gym_kwargs: passed to ``gymnasium.make``.
        **fields: any other :class:`~torchrl_htse.tasks.Task` field (``route_class``, ``arena``, ...).

    Examples:
        >>> task = GymTask("Pendulum-v1", position_key="observation")
        >>> task.name, task.max_steps
        ('gym:Pendulum-v1', 200)
        >>> task.dims()
        {'observation': 3, 'action': 1, 'behaviour': 3}
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env_id must be a gymnasium id, got {env_id!r}")
    id_steps = _gym_id_max_steps(env_id)
    steps = id_steps if max_steps is None else max_steps
    if steps is None:
        raise ValueError(
            f"max_steps: {env_id!r} has no episode limit of its own; give one (e.g. --max-steps 500)"
        )
    check_positive_int("max_steps", steps)
    if gym_kwargs is not None and not isinstance(gym_kwargs, dict):
        raise ValueError(f"gym_kwargs must be a dict (a JSON object), got {type(gym_kwargs).__name__}")
    kwargs_json = json.dumps(gym_kwargs or {}, sort_keys=True)
    if success_key is not None:
        fields.setdefault("success", success_from_key(success_key))
    return Task(
        name=fields.pop("name", f"gym:{env_id}"),
        make_env=partial(_make_gym_batch, env_id, position_key, steps, success_key, kwargs_json),
        max_steps=steps,
        **fields,
    )
