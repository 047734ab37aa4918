"""Configuration dataclasses of the population recipes, with the paper's defaults.

Recipes subclass these with their task's defaults; tyro turns every field into a command-line flag
(``--help`` lists them with the docstring under each field). :meth:`PopulationConfig.validate` fails
at once, naming the field and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

TASKS: tuple[str, ...] = ("point", "maze", "intersection")


def require_positive_ints(cfg: object, *names: str, allow_none: bool = False) -> None:
    """Raise ``ValueError`` naming the first of ``names`` that is not a positive int (or None if allowed).

    Examples:
        >>> require_positive_ints(PopulationConfig(iterations=0), "num_agents", "iterations")
        Traceback (most recent call last):
        ...
        ValueError: iterations must be a positive int, got 0
    """
    for name in names:
        value = getattr(cfg, name)
        if allow_none and value is None:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(
                f"{name} must be a positive int{' or None' if allow_none else ''}, got {value!r}"
            )


def require_positive(cfg: object, *names: str) -> None:
    """Raise ``ValueError`` naming the first of ``names`` that is not a number > 0."""
    for name in names:
        value = getattr(cfg, name)
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")


@dataclass
class PopulationConfig:
    """What every population algorithm here (HTSE, DvD-PPO, QD-PPO) is configured by."""

    env: str = "point"
    """task: point, maze or intersection"""
    num_agents: int = 10
    """N, the population size (paper: 10)"""
    envs_per_agent: int = 16
    """E, environments each agent collects from"""
    steps_per_iteration: int = 200
    """environment steps per environment per PPO iteration"""
    iterations: int = 300
    """PPO iterations of the population"""
    lr: float = 3e-4
    """Adam learning rate (paper: 3e-4)"""
    minibatch_size: int = 128
    """PPO minibatch, samples per agent (paper: 128)"""
    gamma: float = 0.99
    """discount (paper: 0.99)"""
    gae_lambda: float = 0.95
    """GAE lambda: how far advantages lean on sampled returns (1) rather than the critic (0)"""
    ppo_epochs: int = 4
    """PPO epochs per iteration"""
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
    wandb: bool = False
    """also log to Weights & Biases"""
    wandb_mode: str = "offline"
    """wandb mode: offline (default, no network), online or disabled"""
    progress: bool = True
    """show a progress bar"""

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""
        if self.env not in TASKS:
            raise ValueError(f"env must be one of {TASKS}, got {self.env!r}")
        require_positive_ints(
            self, "num_agents", "envs_per_agent", "steps_per_iteration", "iterations", "minibatch_size",
            "ppo_epochs", "eval_interval", "checkpoint_interval",
        )  # fmt: skip
        if self.num_agents < 2:
            raise ValueError(f"num_agents must be >= 2 for a population, got {self.num_agents}")
        require_positive(self, "lr")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        if self.wandb_mode not in ("offline", "online", "disabled"):
            raise ValueError(f"wandb_mode must be offline, online or disabled, got {self.wandb_mode!r}")

    @property
    def frames_per_iteration(self) -> int:
        """Frames collected per iteration over the whole population."""
        return self.num_agents * self.envs_per_agent * self.steps_per_iteration


@dataclass
class HTSEConfig(PopulationConfig):
    """HTSE on top of the population settings (paper Sec. III, defaults of Sec. IV)."""

    data_envs: int = 32
    """environments of the novelty-seeking data policy"""
    data_frames: int = 640_000
    """frames the data policy collects into the trajectory dataset"""
    window: int = 50
    """T, steps of a trajectory window of the embedding model (paper: 50 POINT/MAZE, 30 intersection)"""
    dataset_capacity: int = 20_000
    """most trajectory windows kept"""
    embedding_steps: int = 600
    """gradient steps of the embedding model"""
    embedding_batch: int = 128
    """trajectories per embedding-model batch"""
    embedding_hidden: int = 64
    """LSTM hidden size of encoder and decoder"""
    embedding_lr: float = 1e-3
    """Adam learning rate of the embedding model"""
    z_dim: int = 8
    """d, size of the latent code z (paper: 8)"""
    alpha: float = 2.0
    """weight of the contrastive term (paper: 2)"""
    temperature: float = 0.07
    """lambda, temperature of the contrastive term (paper: 0.07)"""
    num_keep: int = 5
    """K, agents kept at each selection (paper: N/2)"""
    selection_interval: int = 50
    """M, iterations between selections (paper: 50 POINT, 100 MAZE)"""
    theta: float = 0.5
    """DPP quality-diversity trade-off in [0, 1) (paper: 0.5)"""
    final_iterations: int | None = 0
    """iterations at the end of the run with no selection: the last population trains for return only
    (0: select every M iterations up to the end, as the paper does; None: one interval, M)"""

    def validate(self) -> None:
        super().validate()
        require_positive_ints(
            self, "data_envs", "data_frames", "window", "dataset_capacity", "embedding_steps", "embedding_batch",
            "embedding_hidden", "z_dim", "num_keep", "selection_interval",
        )  # fmt: skip
        if self.embedding_batch < 3:
            raise ValueError(
                f"embedding_batch must be >= 3 (the contrastive term needs negatives), got {self.embedding_batch}"
            )
        final = self.final_iterations
        if final is not None and (
            not isinstance(final, int) or isinstance(final, bool) or not 0 <= final < self.iterations
        ):
            raise ValueError(
                f"final_iterations must be None or an int in [0, iterations - 1] = [0, {self.iterations - 1}], "
                f"got {final!r}"
            )
        if not self.num_keep < self.num_agents:
            raise ValueError(
                f"num_keep must be in [1, num_agents - 1] = [1, {self.num_agents - 1}], got {self.num_keep}"
            )
        if not 0 <= self.theta < 1:
            raise ValueError(f"theta must be in [0, 1), got {self.theta!r}")
        require_positive(self, "alpha", "temperature", "embedding_lr")

    def selects_after(self, iteration: int) -> bool:
        """Whether a DPP selection follows ``iteration`` (1-based): every M iterations, never in the final
        ``final_iterations`` (M if None) nor after the last iteration, so the last population is the one
        reported.

        Examples:
            >>> cfg = HTSEConfig(iterations=300, selection_interval=50, final_iterations=100)
            >>> [i for i in range(1, 301) if cfg.selects_after(i)]
            [50, 100, 150]
            >>> cfg = HTSEConfig(iterations=300, selection_interval=50, final_iterations=None)
            >>> [i for i in range(1, 301) if cfg.selects_after(i)]
            [50, 100, 150, 200]
        """
        final = self.selection_interval if self.final_iterations is None else self.final_iterations
        return iteration % self.selection_interval == 0 and iteration + final < self.iterations


def config_from_dict(cls: type, values: dict) -> PopulationConfig:
    """Rebuild a config saved as JSON (unknown keys are refused, paths restored)."""
    names = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(names)
    if unknown:
        raise ValueError(f"saved config has fields {sorted(unknown)} that {cls.__name__} does not know")
    out = dict(values)
    for key in ("runs", "resume"):
        if out.get(key) is not None:
            out[key] = Path(out[key])
    return cls(**out)
