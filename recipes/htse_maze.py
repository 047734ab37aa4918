"""HTSE on MAZE: the algorithm of ``htse_point.py`` with the paper's MAZE settings.

MAZE has three walls to pass in sequence (400-step episodes); the paper selects every M = 100
iterations there. Everything else — data policy, embedding model, population, DPP selection and
mutation, run directory and resume — is the POINT recipe's, run on ``--env maze``.

    python recipes/htse_maze.py --help
    python recipes/htse_maze.py --resume runs/htse_maze-<time>
"""

from __future__ import annotations

from dataclasses import dataclass

import tyro
from htse_point import Config as PointConfig
from htse_point import main


@dataclass
class Config(PointConfig):
    """HTSE on MAZE with the paper's settings (N = 10, K = 5, M = 100, T = 50, d = 8)."""

    env: str = "maze"
    """task: point or maze"""
    selection_interval: int = 100
    """M, iterations between selections (paper: 100 on MAZE)"""
    iterations: int = 1200
    """PPO iterations of the population"""
    data_frames: int = 640_000
    """frames the data policy collects into the trajectory dataset"""
    gae_lambda: float = 0.95
    """GAE lambda: with POINT's 1.0 an agent was at the goal in 3 of 48 evaluations (seed 0), with
    0.95 in 13"""
    final_iterations: int | None = 0
    """iterations at the end with no selection (0: select every M iterations up to the end)"""


if __name__ == "__main__":
    main(tyro.cli(Config))
