"""Task: everything the library knows about one task, in one object, and the registry of named tasks."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import (
    BatchSizeTransform,
    Compose,
    EnvBase,
    ParallelEnv,
    RenameTransform,
    Transform,
    TransformedEnv,
)

from torchrl_htse._keys import MASK, NEXT, POSITION
from torchrl_htse._validation import check_batch_shape, check_positive_int

#: ``make_env(batch_shape, seed=None) -> EnvBase``: builds the task's environment for a batch shape.
EnvFactory = Callable[..., EnvBase]
#: Maps one evaluation episode per agent (a tensordict ``[N, T]`` with ``("collector", "mask")``) to ``[N]``.
EpisodeFn = Callable[[TensorDictBase], torch.Tensor]
#: ``render(episode, steps, size) -> uint8 [N, len(steps), H, W, 3]``: frames of one episode per agent.
RenderFn = Callable[[TensorDictBase, Sequence[int], int], Any]

#: Algorithms whose recipe defaults a task may set (:attr:`Task.defaults`); ``"population"`` applies to all.
ALGORITHMS: tuple[str, ...] = ("population", "htse", "dvd", "qd", "map_elites")


@dataclass(frozen=True, kw_only=True)
class Task:
    """All the library knows about one task: how to build its environment, and how to grade and draw it.

    The machinery (recipes, evaluation, metrics, figures, selection) asks a :class:`Task` and never the
    task's name. What only :attr:`make_env`, :attr:`max_steps` and the behaviour key need works for every
    task: returns, reward curves, trajectory distances, Vendi score, coverage and QD-score (on bounds derived
    from the data when the task gives no :attr:`arena`). Success, route classes and the arena picture come in
    where the task has them.

    Keyword Args:
        name: the task's name (``--env`` of the recipes, run-directory names).
        make_env: ``make_env(batch_shape, seed=None) -> EnvBase`` whose batch size is ``batch_shape`` (a
            tuple such as ``(N, E)``) and which writes :attr:`behaviour_key` (``"position"``) at every step
            and at reset. A top-level function (or a :func:`functools.partial` of one), so that worker
            processes can build it.
        max_steps: the most steps of one episode (evaluation rollouts and the data policy run this long).
        one_simulation_per_process: the simulator allows one instance per process (libsumo): evaluation
            then runs in a worker process (:meth:`build` with ``in_worker=True``).
        behaviour_key: the entry trajectories are compared on (distances, Vendi score, archive, figures).
        success: ``success(episode) -> [N] bool`` (see :data:`EpisodeFn`); None: the task has no success test.
        route_class: ``route_class(episode) -> [N] long``, an index into :attr:`route_names`.
        route_names: the name of each route class (or style).
        arena: ``(x_min, x_max, y_min, y_max)`` of the grid archive behind coverage and QD-score; None
            derives it from the positions of each evaluation.
        qd_offset: a lower bound on the return, subtracted in the QD-score; None derives it from each
            evaluation (its lowest return).
        archive_metrics: whether coverage and QD-score (a grid over final positions) mean something here.
        time_aligned: compare trajectories step by step in time (padded after their end) rather than
            resampled along their path; for tasks where *when* matters, not only *where*.
        draw: ``draw(ax)`` draws the task's layout under trajectory figures.
        figures: ``figures(final, snapshots, figure_path)`` replaces the trajectory figures of a run's
            report: ``final`` the final :class:`~torchrl_htse.experiment.Evaluation`, ``snapshots`` the
            report's population snapshots, ``figure_path(name) -> Path``.
        episode_metrics: ``episode_metrics(episode) -> dict`` of extra metrics of one evaluation.
        render: ``render(episode, steps, size) -> uint8 [N, len(steps), H, W, 3]``: video frames of one
            evaluation episode per agent at the given steps (:mod:`torchrl_htse.video`); it raises
            :class:`~torchrl_htse.video.RenderUnavailable` where it cannot run. None: videos animate the
            behaviour trajectories over :attr:`draw`.
        defaults: recipe defaults by algorithm (:data:`ALGORITHMS`): ``{"population": {...}, "htse": {...}}``;
            the algorithm's own entry wins over ``"population"``.
        description: one line about the task.

    Examples:
        >>> from torchrl_htse.envs import PointEnv
        >>> task = Task.from_env(lambda shape, seed=None: PointEnv(shape, seed=seed), max_steps=200, name="my_point")
        >>> env = task.build((2, 3), seed=0)
        >>> env.batch_size, task.max_steps, task.success is None
        (torch.Size([2, 3]), 200, True)
    """

    name: str
    make_env: EnvFactory
    max_steps: int
    one_simulation_per_process: bool = False
    behaviour_key: NestedKey = POSITION
    success: EpisodeFn | None = None
    route_class: EpisodeFn | None = None
    route_names: tuple[str, ...] = ()
    arena: tuple[float, float, float, float] | None = None
    qd_offset: float | None = None
    archive_metrics: bool = True
    time_aligned: bool = False
    draw: Callable[[Any], None] | None = None
    figures: Callable[..., None] | None = None
    episode_metrics: Callable[[TensorDictBase], dict[str, float]] | None = None
    render: RenderFn | None = None
    defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if not callable(self.make_env):
            raise ValueError(
                f"make_env must be callable (batch_shape, seed=None) -> EnvBase, got {self.make_env!r}"
            )
        check_positive_int("max_steps", self.max_steps)
        for hook in ("success", "route_class", "draw", "figures", "episode_metrics", "render"):
            value = getattr(self, hook)
            if value is not None and not callable(value):
                raise ValueError(f"{hook} must be callable or None, got {type(value).__name__}")
        if self.route_class is not None and not self.route_names:
            raise ValueError("route_names must name every route class when route_class is given")
        if self.arena is not None:
            arena = tuple(float(v) for v in self.arena)
            if len(arena) != 4 or not (arena[1] > arena[0] and arena[3] > arena[2]):
                raise ValueError(
                    f"arena must be (x_min, x_max, y_min, y_max) with max > min, got {self.arena!r}"
                )
            object.__setattr__(self, "arena", arena)
        unknown = set(self.defaults) - set(ALGORITHMS)
        if unknown:
            raise ValueError(f"defaults: keys must be among {ALGORITHMS}, got {sorted(unknown)}")
        object.__setattr__(self, "route_names", tuple(self.route_names))
        object.__setattr__(self, "defaults", {k: dict(v) for k, v in self.defaults.items()})

    @classmethod
    def from_env(
        cls,
        make_env: EnvFactory,
        *,
        max_steps: int,
        position_key: NestedKey = POSITION,
        name: str = "custom",
        **fields: Any,
    ) -> Task:
        """A task around any TorchRL environment factory ``make_env(batch_shape, seed=None) -> EnvBase``.

        ``position_key`` is where the env writes the behaviour the population is compared on; when it is
        not ``"position"`` the entry is copied there (the original stays). Any other :class:`Task` field
        (``success``, ``route_class``, ``arena``, ``defaults``, ...) may be given.

        Examples:
            >>> from torchrl_htse.envs import PointEnv
            >>> task = Task.from_env(lambda shape, seed=None: PointEnv(shape, seed=seed), max_steps=200)
            >>> task.build((2, 1)).reset()["position"].shape
            torch.Size([2, 1, 2])
        """
        if position_key != POSITION:
            make_env = partial(_with_position, make_env, position_key)
        return cls(name=name, make_env=make_env, max_steps=max_steps, **fields)

    def build(
        self, batch_shape: int | tuple[int, ...], seed: int | None = None, *, in_worker: bool = False
    ) -> EnvBase:
        """The task's environment with batch size ``batch_shape``, checked.

        With ``in_worker=True`` the environment is built and stepped in a worker process (a
        :class:`~torchrl.envs.ParallelEnv` of one worker, reshaped back to ``batch_shape``), which lets a
        second simulation live beside this process's own where the simulator allows one per process.

        Raises:
            ValueError: if the environment's batch size is not ``batch_shape`` or it has no behaviour key.
        """
        shape = tuple(check_batch_shape("batch_shape", batch_shape))
        if in_worker:
            worker = ParallelEnv(1, partial(self.make_env, shape, seed), mp_start_method="spawn")
            return TransformedEnv(
                worker,
                Compose(BatchSizeTransform(reshape_fn=partial(_reshape, shape=shape)), _StepWholeBatch()),
            )
        env = self.make_env(shape, seed=seed)
        if not isinstance(env, EnvBase):
            raise ValueError(
                f"task {self.name!r}: make_env must return a TorchRL EnvBase, got {type(env).__name__}"
            )
        if tuple(env.batch_size) != shape:
            close_env(env)
            raise ValueError(
                f"task {self.name!r}: make_env{shape} returned an env of batch size {list(env.batch_size)}; it must "
                f"be exactly batch_shape = {list(shape)}"
            )
        if self.behaviour_key not in env.observation_spec.keys(True):
            keys = list(env.observation_spec.keys(True, True))
            close_env(env)
            raise ValueError(
                f"task {self.name!r}: the env must write the behaviour key {self.behaviour_key!r} at every step; "
                f"its observation spec has {keys} (Task.from_env(..., position_key=KEY) copies KEY there)"
            )
        return env

    def dims(self) -> dict[str, int]:
        """Sizes of the observation, the action and the behaviour (read from the specs of a one-env batch).

        Examples:
            >>> from torchrl_htse.tasks import get_task
            >>> get_task("point").dims()
            {'observation': 6, 'action': 2, 'behaviour': 2}
        """
        env = self.build((1, 1))
        try:
            return {
                "observation": env.observation_spec["observation"].shape[-1],
                "action": env.action_spec_unbatched.shape[-1],
                "behaviour": env.observation_spec[self.behaviour_key].shape[-1],
            }
        finally:
            close_env(env)

    def defaults_for(self, algorithm: str) -> dict[str, Any]:
        """The recipe defaults of ``algorithm`` on this task (its own entry over ``"population"``).

        Examples:
            >>> from torchrl_htse.tasks import get_task
            >>> get_task("point").defaults_for("htse")["gae_lambda"]
            1.0
            >>> get_task("maze").defaults_for("qd")  # MAZE's "population" entry (every method's) and QD-PPO's own
            {'max_action_scale': 1.5, 'steps_per_iteration': 100, 'iterations': 1200, 'eval_interval': 25, 'checkpoint_interval': 25, 'gae_lambda': 0.95}
            >>> get_task("point").defaults_for("dvd")["gae_lambda"]  # picked by DvD-PPO's own tuning sweep
            1.0
        """
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        return {**self.defaults.get("population", {}), **self.defaults.get(algorithm, {})}

    @property
    def slug(self) -> str:
        """The name as it can stand in a folder name (``gym:PointMaze_UMaze-v3`` -> ``gym-PointMaze_UMaze-v3``)."""
        return re.sub(r"[^A-Za-z0-9_.-]+", "-", self.name)


def success_from_key(key: NestedKey) -> EpisodeFn:
    """A :attr:`Task.success` test: the boolean entry ``("next", key)`` was true at a valid step.

    Examples:
        >>> from tensordict import TensorDict
        >>> ep = TensorDict({("next", "success"): torch.tensor([[[False], [True]], [[False], [False]]]),
        ...                  ("collector", "mask"): torch.tensor([[True, True], [True, True]])}, [2, 2])
        >>> success_from_key("success")(ep).tolist()
        [True, False]
    """
    return partial(_entry_true_at_valid_step, key=key)


def _entry_true_at_valid_step(episode: TensorDictBase, *, key: NestedKey) -> torch.Tensor:
    full = (NEXT, *key) if isinstance(key, tuple) else (NEXT, key)
    value = episode.get(full).reshape(episode.batch_size).bool()
    return (value & episode.get(MASK)).any(-1)


def episode_trajectory(
    episode: TensorDictBase, key: NestedKey = POSITION
) -> tuple[torch.Tensor, torch.Tensor]:
    """The behaviour of each agent's evaluation episode ``[N, T]``, padded after its end with its last value.

    Returns ``(trajectories [N, T, D], lengths [N])`` from ``("next", key)`` and ``("collector", "mask")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ep = TensorDict({("next", "position"): torch.arange(6.0).view(1, 3, 2),
        ...                  ("collector", "mask"): torch.tensor([[True, True, False]])}, [1, 3])
        >>> positions, lengths = episode_trajectory(ep)
        >>> positions[0].tolist(), lengths.tolist()
        ([[0.0, 1.0], [2.0, 3.0], [2.0, 3.0]], [2])
    """
    full = (NEXT, *key) if isinstance(key, tuple) else (NEXT, key)
    mask = episode.get(MASK)
    lengths = mask.sum(-1)
    if (lengths < 1).any():
        raise ValueError("episode: every agent needs at least one valid step in ('collector', 'mask')")
    positions = episode.get(full)
    last = positions[torch.arange(len(lengths)), lengths - 1]
    after = torch.arange(positions.shape[1])[None] >= lengths[:, None]
    return torch.where(after[..., None], last[:, None], positions), lengths


def close_env(env: EnvBase) -> None:
    """Close ``env`` whether or not it ever started (a batched env that never ran is already closed)."""
    if not env.is_closed:
        env.close(raise_if_closed=False)


def _with_position(make_env: EnvFactory, position_key: NestedKey, batch_shape, seed=None) -> EnvBase:
    env = make_env(batch_shape, seed=seed)
    return TransformedEnv(env, RenameTransform([position_key], [POSITION], create_copy=True))


def _reshape(tensordict: TensorDictBase, shape: tuple[int, ...]) -> TensorDictBase:
    return tensordict.reshape(shape)


class _StepWholeBatch(Transform):
    """Drops the partial-step mask (``"_step"``) on its way to a one-worker ParallelEnv.

    ``rollout(..., break_when_all_done=True)`` asks to step only the copies that are not done yet, and a
    ParallelEnv can only leave out whole workers. The worker's env steps every copy anyway and the
    collector masks what comes after an episode's end, so the worker steps its whole batch, as the same
    env does in this process.
    """

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.pop("_step", None)
        return tensordict
