"""DvD-PPO's trainer pieces: its config, its population (PPO + DvD's log-det term) and its lambda schedule.

DvD-PPO (Parker-Holder et al., 2020, "Effective Diversity in Population Based Reinforcement Learning")
trains the N agents jointly on the sum of their PPO losses minus ``lambda log det(K)``
(:class:`~torchrl_htse.baselines.dvd.DvDLoss`); ``lambda`` is fixed (the HTSE paper's 0.01) or adapted by
DvD's Thompson-sampling bandit (:class:`~torchrl_htse.baselines.dvd.DvDBandit`). There is no selection:
every agent is kept for the whole run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from torchrl_htse.experiment import (
    Evaluation,
    Population,
    PopulationConfig,
    evaluate_population,
    make_population,
)

from ._bandit import DvDBandit
from ._loss import DvDLoss

#: What "selection" means for DvD-PPO, written to its ``summary.json``.
DVD_SELECTION = (
    "none: DvD-PPO trains all N agents jointly for the whole run; no agent is kept, replaced or mutated"
)


@dataclass
class DvDConfig(PopulationConfig):
    """DvD-PPO on top of the population settings (the HTSE paper's baseline setting)."""

    algorithm: ClassVar[str] = "dvd"

    dvd_lambda: float = 0.01
    """lambda, weight of -log det(K) (HTSE paper: 0.01, searched over 0.001, 0.01, 0.1, 0.5)"""
    adaptive_lambda: bool = False
    """choose lambda every iteration by DvD's Thompson-sampling bandit over lambda_arms"""
    lambda_arms: tuple[float, ...] = (0.0, 0.5)
    """the bandit's values of lambda (DvD: 0 and 0.5)"""
    dvd_states: int = 20
    """shared states the behavioural embeddings are computed on (DvD: 20)"""

    def __post_init__(self) -> None:
        self.lambda_arms = tuple(self.lambda_arms)  # a list when read back from config.json

    def validate(self) -> None:
        super().validate()
        if not (
            isinstance(self.dvd_lambda, int | float)
            and math.isfinite(self.dvd_lambda)
            and self.dvd_lambda >= 0
        ):
            raise ValueError(f"dvd_lambda must be a finite float >= 0, got {self.dvd_lambda!r}")
        if len(self.lambda_arms) < 2 or not all(math.isfinite(a) and a >= 0 for a in self.lambda_arms):
            raise ValueError(f"lambda_arms must hold at least 2 finite floats >= 0, got {self.lambda_arms!r}")
        if isinstance(self.dvd_states, bool) or not isinstance(self.dvd_states, int) or self.dvd_states < 2:
            raise ValueError(f"dvd_states must be an int >= 2, got {self.dvd_states!r}")


def make_dvd_population(cfg: DvDConfig) -> tuple[Population, DvDLoss]:
    """N fresh PPO agents trained jointly with DvD's term ``-lambda log det(K)`` on every minibatch.

    Returns the population and its :class:`~torchrl_htse.baselines.dvd.DvDLoss` (set its ``coef`` to change
    ``lambda``, see :class:`DvDLambda`); the PPO statistics then include ``loss_diversity``,
    ``log_det`` and ``kernel_mean``.

    Examples:
        >>> from torchrl_htse.baselines.dvd import DvDConfig, make_dvd_population
        >>> population, dvd = make_dvd_population(DvDConfig(num_agents=3, envs_per_agent=2, steps_per_iteration=8))
        >>> dvd.coef, dvd.num_states, population.ppo.extra_loss is dvd
        (0.01, 20, True)
        >>> population.collector.shutdown()
    """
    population = make_population(
        cfg, extra_loss=lambda actor: DvDLoss(actor, coef=cfg.dvd_lambda, num_states=cfg.dvd_states)
    )
    return population, population.ppo.extra_loss


class DvDLambda:
    """DvD-PPO's ``lambda`` for each iteration: ``cfg.dvd_lambda``, or DvD's bandit with ``cfg.adaptive_lambda``.

    Use every iteration::

        dvd.coef = schedule.sample()                 # before the PPO update
        ...                                          # update, evaluate (or not)
        schedule.update(collector, evaluation)       # bandit feedback: the best agent's return now

    With the bandit (:class:`~torchrl_htse.baselines.dvd.DvDBandit` over ``cfg.lambda_arms``, seeded from
    ``cfg.seed``) the feedback is the best deterministic evaluation return after the iteration, as in
    DvD; :meth:`update` reuses the iteration's evaluation when there is one and evaluates otherwise.
    With a fixed ``lambda`` :meth:`update` does nothing.

    Args:
        cfg: the DvD-PPO settings.

    Keyword Args:
        eval_seed: seed of the feedback evaluations (the report's, so that they are the same rollouts).

    Examples:
        >>> from torchrl_htse.baselines.dvd import DvDConfig, DvDLambda
        >>> DvDLambda(DvDConfig(dvd_lambda=0.1), eval_seed=1).sample()
        0.1
        >>> DvDLambda(DvDConfig(adaptive_lambda=True), eval_seed=1).sample() in (0.0, 0.5)
        True
    """

    def __init__(self, cfg: DvDConfig, *, eval_seed: int) -> None:
        self.value = float(cfg.dvd_lambda)
        self.task = cfg.task
        self.eval_seed = eval_seed
        self.bandit = DvDBandit(cfg.lambda_arms, seed=cfg.seed + 5) if cfg.adaptive_lambda else None

    def sample(self) -> float:
        """The ``lambda`` of the coming iteration."""
        return self.value if self.bandit is None else self.bandit.sample()

    def update(self, collector, evaluation: Evaluation | None = None) -> None:
        """Feeds the bandit the best agent's deterministic return after the iteration (no-op with a fixed lambda)."""
        if self.bandit is None:
            return
        if evaluation is None:
            evaluation = evaluate_population(collector, self.task, seed=self.eval_seed)
        self.bandit.update(evaluation.returns.max().item())

    def arm_counts(self) -> dict[str, int]:
        """How many iterations each ``lambda`` was played (``{str(lambda): count}``; empty with a fixed lambda)."""
        if self.bandit is None:
            return {}
        return {
            str(arm): sum(1 for a, _, _ in self.bandit.history if a == k)
            for k, arm in enumerate(self.bandit.arms)
        }

    def state_dict(self) -> dict[str, Any]:
        return {"value": self.value, "bandit": None if self.bandit is None else self.bandit.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.value = float(state["value"])
        if self.bandit is not None:
            self.bandit.load_state_dict(state["bandit"])
