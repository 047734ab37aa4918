"""DvD's adaptive diversity weight: a Thompson-sampling bandit over a few values of lambda."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["DvDBandit"]


class DvDBandit:
    """Chooses DvD's diversity weight ``lambda`` each iteration by Thompson sampling (Parker-Holder et al., 2020).

    DvD adapts the weight of its log-determinant term online: each arm is a value of ``lambda``
    (DvD: ``{0, 0.5}``), played for one iteration; the arm is rewarded when the population's score
    (DvD: the best agent's return) after that iteration beats the best of the ``lookback`` scores
    before it. Each arm keeps a Beta posterior over its success probability, computed from the last
    ``window`` feedbacks; :meth:`sample` draws once from every posterior and plays the largest
    draw. The first ``warmup`` choices are uniformly random. This follows DvD's reference bandit,
    including its half success for a tie (``(sign(gain) + 1) / 2``).

    Use::

        lam = bandit.sample()        # before the iteration
        dvd_loss.coef = lam          # train one iteration with it
        bandit.update(best_return)   # after: feedback for the arm played

    Args:
        arms: the values of ``lambda`` to choose from, at least 2, each >= 0.

    Keyword Args:
        window: number of most recent feedbacks the posteriors are built from.
        lookback: number of previous scores an improvement is measured against.
        warmup: number of first choices made uniformly at random.
        seed: seed of the bandit's own random generator (``None``: fresh entropy).

    Raises:
        ValueError: if an argument is out of range, or :meth:`update` is called without a
            :meth:`sample` before it or with a non-finite score.

    Examples:
        >>> from torchrl_htse.baselines.dvd import DvDBandit
        >>> bandit = DvDBandit((0.0, 0.5), lookback=2, warmup=2, seed=0)
        >>> for score in [1.0, 2.0, 3.0, 2.5, 4.0, 5.0]:
        ...     lam = bandit.sample()  # set the DvD loss's coef to lam, train, evaluate
        ...     bandit.update(score)
        >>> lam in (0.0, 0.5), [f for _, _, f in bandit.history]  # improvement over the 2 before?
        (True, [None, None, 1.0, 0.0, 1.0, 1.0])
        >>> sum(a + b for a, b in bandit.posterior())  # Beta(1, 1) priors + 4 feedbacks
        8.0
    """

    def __init__(
        self,
        arms: Sequence[float] = (0.0, 0.5),
        *,
        window: int = 50,
        lookback: int = 5,
        warmup: int = 5,
        seed: int | None = None,
    ) -> None:
        arms = tuple(arms)
        if len(arms) < 2 or not all(
            isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and a >= 0
            for a in arms
        ):
            raise ValueError(f"arms: expected at least 2 finite floats >= 0, got {arms!r}")
        for name, value, low in (("window", window, 1), ("lookback", lookback, 1), ("warmup", warmup, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
        self.arms = tuple(float(a) for a in arms)
        self.window = window
        self.lookback = lookback
        self.warmup = warmup
        self._rng = np.random.default_rng(seed)
        self.arm: int | None = None
        self._pending = False
        #: ``(arm, score, feedback)`` per completed iteration; feedback is None before ``lookback`` scores.
        self.history: list[tuple[int, float, float | None]] = []

    @property
    def value(self) -> float | None:
        """The ``lambda`` of the arm played last (None before the first :meth:`sample`)."""
        return None if self.arm is None else self.arms[self.arm]

    def posterior(self) -> list[tuple[float, float]]:
        """The Beta parameters ``(alpha, beta)`` of every arm, from the last ``window`` feedbacks."""
        feedback = [(arm, f) for arm, _, f in self.history if f is not None][-self.window :]
        return [
            (1.0 + sum(f for a, f in feedback if a == k), 1.0 + sum(1.0 - f for a, f in feedback if a == k))
            for k in range(len(self.arms))
        ]

    def sample(self) -> float:
        """Chooses the arm for the coming iteration and returns its ``lambda``."""
        if len(self.history) < self.warmup:
            self.arm = int(self._rng.integers(len(self.arms)))
        else:
            draws = [self._rng.beta(a, b) for a, b in self.posterior()]
            self.arm = int(np.argmax(draws))
        self._pending = True
        return self.arms[self.arm]

    def update(self, score: float) -> None:
        """Records the population's ``score`` after an iteration played with the last sampled arm."""
        if not self._pending:
            raise ValueError("update: call sample() before each update() (no arm was played)")
        score = float(score)
        if not math.isfinite(score):
            raise ValueError(f"score: expected a finite float, got {score!r}")
        previous = [s for _, s, _ in self.history][-self.lookback :]
        feedback = None
        if len(previous) == self.lookback:
            best = max(previous)
            feedback = 1.0 if score > best else 0.0 if score < best else 0.5
        self.history.append((self.arm, score, feedback))
        self._pending = False

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: history, last arm and the random generator's state."""
        return {
            "arms": self.arms,
            "history": list(self.history),
            "arm": self.arm,
            "pending": self._pending,
            "rng": self._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict` (the arms must be the same).

        Raises:
            ValueError: if the saved arms differ from this bandit's.
        """
        if tuple(state["arms"]) != self.arms:
            raise ValueError(
                f"state: saved arms {tuple(state['arms'])} differ from this bandit's {self.arms}"
            )
        self.history = [tuple(h) for h in state["history"]]
        self.arm = state["arm"]
        self._pending = bool(state["pending"])
        self._rng.bit_generator.state = state["rng"]
