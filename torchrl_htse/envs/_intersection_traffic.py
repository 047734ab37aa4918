"""Crossing traffic of the intersection task: how many cars, and when they reach the ego's lane."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Allowed values of :attr:`CrossingTraffic.directions`.
DIRECTIONS: tuple[str, ...] = ("both", "alternate", "south", "north")


@dataclass(frozen=True)
class CrossingTraffic:
    """Crossing cars of one episode, drawn afresh at every reset from the copy's seeded generator.

    Car ``i`` reaches the ego's lane (its centre crosses the lane's centre line, driving at its maximum
    speed) ``arrival_i`` seconds after the reset: ``arrival_0 ~ U(first_arrival)`` and
    ``arrival_{i+1} = arrival_i + U(headway)``. Each car comes from the north (driving south) or the
    south (driving north): at random with ``directions="both"``, turn about (the first at random) with
    ``"alternate"``. Cars never yield to the ego.

    Args:
        cars: number of crossing cars per episode (>= 0).
        first_arrival: ``(low, high)`` seconds after reset at which the first car reaches the ego's lane.
        headway: ``(low, high)`` seconds between the arrivals of consecutive cars. Cars less than about
            0.9 s apart in the same lane brake for the one ahead, which makes their arrival a little later.
        directions: ``"both"``, ``"alternate"``, ``"south"`` (all cars drive south) or ``"north"``.

    Examples:
        >>> t = CrossingTraffic(cars=3, first_arrival=(4.0, 4.0), headway=(2.0, 2.0), directions="south")
        >>> arrivals, southbound = t.sample(np.random.default_rng(0))
        >>> arrivals.tolist(), southbound.tolist()
        ([4.0, 6.0, 8.0], [True, True, True])
        >>> t.latest_arrival
        8.0
    """

    cars: int = 2
    first_arrival: tuple[float, float] = (4.0, 8.0)
    headway: tuple[float, float] = (1.5, 4.0)
    directions: str = "both"

    def __post_init__(self) -> None:
        if not isinstance(self.cars, int) or isinstance(self.cars, bool) or self.cars < 0:
            raise ValueError(f"traffic.cars must be an int >= 0, got {self.cars!r}")
        for name in ("first_arrival", "headway"):
            low, high = getattr(self, name)
            if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= high):
                raise ValueError(
                    f"traffic.{name} must be (low, high) seconds with 0 < low <= high, got {(low, high)}"
                )
        if self.directions not in DIRECTIONS:
            raise ValueError(f"traffic.directions must be one of {DIRECTIONS}, got {self.directions!r}")

    @classmethod
    def dense(cls) -> CrossingTraffic:
        """Dense traffic, directions taking turns: a car every 0.5 s, one per second in each lane, no gap to rush through."""
        return cls(cars=16, first_arrival=(1.5, 2.0), headway=(0.45, 0.55), directions="alternate")

    @property
    def latest_arrival(self) -> float:
        """Latest possible arrival of the last car (seconds after reset)."""
        return self.first_arrival[1] + max(self.cars - 1, 0) * self.headway[1]

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Arrival times ``[cars]`` (seconds, increasing) and whether each car drives south ``[cars]``."""
        first = rng.uniform(*self.first_arrival)
        gaps = rng.uniform(*self.headway, size=max(self.cars - 1, 0))
        arrivals = first + np.concatenate([[0.0], np.cumsum(gaps)])[: self.cars]
        if self.directions == "both":
            southbound = rng.random(self.cars) < 0.5
        elif self.directions == "alternate":
            southbound = (np.arange(self.cars) + rng.integers(2)) % 2 == 0
        else:
            southbound = np.full(self.cars, self.directions == "south")
        return arrivals, southbound
