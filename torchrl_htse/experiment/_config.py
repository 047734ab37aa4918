"""Configuration dataclasses of the population recipes, with the paper's defaults.

Recipes subclass these with their task's defaults; tyro turns every field into a command-line flag
(``--help`` lists them with the docstring under each field). :meth:`PopulationConfig.validate` fails
at once, naming the field and what is allowed.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

from torchrl_htse._cores import affinity_cores
from torchrl_htse._validation import check_positive, check_positive_int
from torchrl_htse.experiment._loggers import logger_names
from torchrl_htse.experiment._threads import MAX_DEFAULT_TRAIN_THREADS, usable_cores
from torchrl_htse.population import PPO_DEFAULTS
from torchrl_htse.tasks import Task, resolve_task

C = TypeVar("C", bound="PopulationConfig")


def require_positive_ints(cfg: object, *names: str, allow_none: bool = False) -> None:
    """Raise ``ValueError`` naming the first of ``names`` that is not a positive int (or None if allowed).

    Examples:
        >>> require_positive_ints(PopulationConfig(iterations=0), "num_agents", "iterations")
        Traceback (most recent call last):
        ...
        ValueError: iterations must be a positive int, got 0
    """
    for name in names:
        check_positive_int(name, getattr(cfg, name), allow_none=allow_none)


def require_positive(cfg: object, *names: str) -> None:
    """Raise ``ValueError`` naming the first of ``names`` that is not a finite number > 0."""
    for name in names:
        check_positive(name, getattr(cfg, name))


@dataclass
class PopulationConfig:
    """What every population algorithm here (HTSE, DvD-PPO, QD-PPO) is configured by."""

    algorithm: ClassVar[str] = "population"
    """which entry of a task's ``defaults`` the recipe takes (see :meth:`for_task`)"""

    env: str = "point"
    """task: a registered task (point, maze, intersection, or one of register_task) or gym:<gymnasium id>"""
    position_key: str | None = None
    """gym:<id> only: the observation entry the behaviour is compared on (copied to 'position')"""
    success_key: str | None = None
    """gym:<id> only: the info entry that says an episode succeeded (e.g. success, is_success)"""
    max_steps: int | None = None
    """gym:<id> only: episode length (default: the id's own limit)"""
    gym_kwargs: str | None = None
    """gym:<id> only: a JSON object passed to gymnasium.make, e.g. '{"continuing_task": false}'"""
    num_agents: int = 10
    """N, the population size (paper: 10)"""
    envs_per_agent: int = 16
    """E, environments each agent collects from"""
    steps_per_iteration: int = 200
    """environment steps per environment per PPO iteration"""
    iterations: int = 300
    """PPO iterations of the population"""
    lr: float = PPO_DEFAULTS.lr
    """Adam learning rate (paper: 3e-4)"""
    anneal_lr: bool = False
    """decay the learning rate linearly over the iterations, to lr / iterations at the last (CleanRL's PPO)"""
    minibatch_size: int = PPO_DEFAULTS.minibatch_size
    """PPO minibatch, samples per agent (paper: 128)"""
    gamma: float = PPO_DEFAULTS.gamma
    """discount (paper: 0.99)"""
    gae_lambda: float = PPO_DEFAULTS.lmbda
    """GAE lambda: how far advantages lean on sampled returns (1) rather than the critic (0)"""
    max_action_scale: float | None = None
    """ceiling on the policies' action-noise scale (pre-tanh standard deviation), every method alike; None:
    no ceiling. PPO grows the scale of agents stuck at a wall, until their samples leave their own route"""
    ppo_epochs: int = PPO_DEFAULTS.num_epochs
    """PPO epochs per iteration"""
    collector_workers: int = 1
    """K processes (or Ray actors) that collect, each stepping envs_per_agent / K environments per agent"""
    ray: str | None = None
    """collect on Ray workers: 'local' (a cluster on this machine), or the address of a running cluster
    (auto, host:6379, ray://host:10001)"""
    threads: int | None = None
    """CPU cores this run may use, for every thread count the library picks (torch's gradient steps, MuJoCo's
    native rollout); default: the TORCHRL_HTSE_THREADS environment variable, else OMP_NUM_THREADS, else the
    process's affinity mask, and never more than that mask. Two runs on one machine: give each its share"""
    train_threads: int | None = None
    """torch threads of the gradient steps (PPO updates, the embedding model's fit; collection keeps one);
    default: the run's cores (threads), at most 4, when collection runs in this process, else 1, and fewer
    while other processes keep some of those cores busy. Set it for runs that must repeat bit for bit (the
    thread count changes how floating-point sums are split)"""
    eval_interval: int = 10
    """iterations between deterministic evaluations of all agents"""
    checkpoint_interval: int = 10
    """iterations between checkpoints"""
    seed: int = 0
    """seed of everything random"""
    runs: Path = Path("runs")
    """folder under which the run directory is created"""
    resume: Path | None = None
    """run directory to resume from its last checkpoint (its saved config is used)"""
    logger: tuple[Literal["csv", "tensorboard", "wandb", "mlflow"], ...] = ("csv",)
    """TorchRL loggers the run also logs to, one or more (--logger csv tensorboard): the CSV files in the run
    directory are always written (csv); tensorboard, wandb and mlflow get the same metric names, the config as
    hyperparameters and the figures (pip install "torchrl-htse[loggers]" for tensorboard and mlflow)"""
    wandb: bool = False
    """also log to Weights & Biases: the same as --logger wandb, kept for older command lines"""
    wandb_mode: str = "offline"
    """wandb mode: offline (default, no network), online or disabled"""
    progress: bool = True
    """show a progress bar"""

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""
        self.task  # noqa: B018 (resolving the task checks env and its gym options)
        require_positive_ints(
            self, "num_agents", "envs_per_agent", "steps_per_iteration", "iterations", "minibatch_size",
            "ppo_epochs", "eval_interval", "checkpoint_interval",
        )  # fmt: skip
        if self.num_agents < 2:
            raise ValueError(f"num_agents must be >= 2 for a population, got {self.num_agents}")
        require_positive(self, "lr")
        if self.max_action_scale is not None:
            require_positive(self, "max_action_scale")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        require_positive_ints(self, "collector_workers")
        require_positive_ints(self, "threads", "train_threads", allow_none=True)
        if self.envs_per_agent % self.collector_workers:
            raise ValueError(
                f"collector_workers must divide envs_per_agent = {self.envs_per_agent} (each worker steps "
                f"envs_per_agent / collector_workers environments per agent), got {self.collector_workers}"
            )
        if self.ray is not None and (not isinstance(self.ray, str) or not self.ray):
            raise ValueError(f"ray must be None, 'local' or a Ray cluster address, got {self.ray!r}")
        logger_names(self.logger)
        if self.wandb_mode not in ("offline", "online", "disabled"):
            raise ValueError(f"wandb_mode must be offline, online or disabled, got {self.wandb_mode!r}")

    def learning_rate(self, iteration: int) -> float:
        """The learning rate of PPO iteration ``iteration`` (1-based): ``lr``, or annealed with :attr:`anneal_lr`.

        Examples:
            >>> cfg = PopulationConfig(lr=1e-3, iterations=4, anneal_lr=True)
            >>> [cfg.learning_rate(i) for i in (1, 2, 4)]
            [0.001, 0.00075, 0.00025]
            >>> PopulationConfig(lr=1e-3).learning_rate(300)
            0.001
        """
        if not self.anneal_lr:
            return self.lr
        return self.lr * (1.0 - (iteration - 1) / self.iterations)

    def training_threads(self) -> int:
        """Torch threads for gradient steps: :attr:`train_threads`, or its default on this machine.

        Examples:
            >>> PopulationConfig(train_threads=3).training_threads()
            3
            >>> PopulationConfig(collector_workers=2).training_threads()  # the workers collect beside it
            1
        """
        if self.train_threads is not None:
            return self.train_threads
        if self.collector_workers > 1 or self.ray is not None:
            return 1
        cores = usable_cores() if self.threads is None else min(self.threads, affinity_cores())
        return min(cores, MAX_DEFAULT_TRAIN_THREADS)

    @property
    def task(self) -> Task:
        """The :class:`~torchrl_htse.tasks.Task` that ``env`` (and the gym options) name."""
        return resolve_task(self.env, **self.task_options)

    @property
    def task_options(self) -> dict[str, Any]:
        """The options that rebuild :attr:`task` with :func:`~torchrl_htse.tasks.resolve_task` (the gym ones given).

        Examples:
            >>> PopulationConfig(env="gym:Pendulum-v1", position_key="observation").task_options
            {'position_key': 'observation'}
        """
        options = {
            "position_key": self.position_key,
            "success_key": self.success_key,
            "max_steps": self.max_steps,
            "gym_kwargs": self.gym_kwargs,
        }
        return {k: v for k, v in options.items() if v is not None}

    @classmethod
    def for_task(cls: type[C], env: str | Task = "point", **overrides: Any) -> C:
        """The config with the task's recipe defaults for this algorithm (:attr:`Task.defaults`), then ``overrides``.

        Examples:
            >>> from torchrl_htse.htse import HTSEConfig
            >>> cfg = HTSEConfig.for_task("point", seed=3)
            >>> cfg.gae_lambda, cfg.iterations, cfg.seed, PopulationConfig.for_task("point").gae_lambda
            (1.0, 700, 3, 0.95)
        """
        name = env.name if isinstance(env, Task) else env
        gym = {
            k: overrides[k]
            for k in ("position_key", "success_key", "max_steps", "gym_kwargs")
            if k in overrides
        }
        task = env if isinstance(env, Task) else resolve_task(env, **gym)
        defaults = task.defaults_for(cls.algorithm)
        known = {f.name for f in fields(cls)}
        unknown = set(defaults) - known
        if unknown:
            raise ValueError(
                f"task {task.name!r}: defaults for {cls.algorithm!r} name fields {sorted(unknown)} that "
                f"{cls.__name__} does not have"
            )
        return cls(**{**defaults, "env": name, **overrides})

    @property
    def frames_per_iteration(self) -> int:
        """Frames collected per iteration over the whole population."""
        return self.num_agents * self.envs_per_agent * self.steps_per_iteration


def config_from_dict(cls: type, values: dict) -> PopulationConfig:
    """Rebuild a config saved as JSON (unknown keys are refused, paths and the logger tuple restored)."""
    names = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(names)
    if unknown:
        raise ValueError(f"saved config has fields {sorted(unknown)} that {cls.__name__} does not know")
    out = dict(values)
    for key in ("runs", "resume"):
        if out.get(key) is not None:
            out[key] = Path(out[key])
    if isinstance(out.get("logger"), list):  # a tuple in the config, a list in JSON
        out["logger"] = tuple(out["logger"])
    return cls(**out)


def parse_config(cls: type[C], args: Sequence[str] | None = None) -> C:
    """The recipe's config from the command line, on the defaults of the task that ``--env`` names.

    ``--help`` lists every field with the docstring under it. A task's defaults (:meth:`PopulationConfig.for_task`)
    come first, so ``--env maze`` takes MAZE's settings and any flag given still wins; with ``--resume`` the
    saved config is used (see :class:`~torchrl_htse.experiment.RecipeRun`).

    Examples:
        >>> from torchrl_htse.htse import HTSEConfig
        >>> parse_config(HTSEConfig, ["--env", "maze", "--seed", "2"]).selection_interval
        100
    """
    import tyro

    argv = list(sys.argv[1:] if args is None else args)
    pre = argparse.ArgumentParser(add_help=False)
    for flag in ("--env", "--position-key", "--success-key", "--max-steps", "--gym-kwargs"):
        pre.add_argument(flag)
    known, _ = pre.parse_known_args(argv)
    env = known.env if known.env is not None else cls.env
    gym = {
        k: v
        for k, v in {
            "position_key": known.position_key,
            "success_key": known.success_key,
            "max_steps": None if known.max_steps is None else int(known.max_steps),
            "gym_kwargs": known.gym_kwargs,
        }.items()
        if v is not None
    }
    try:
        default = cls.for_task(env, **gym)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    return tyro.cli(cls, default=default, args=argv)
