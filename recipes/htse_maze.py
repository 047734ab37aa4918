"""HTSE on MAZE: the algorithm of ``htse_point.py`` on ``--env maze``, with MAZE's settings.

MAZE has three walls to pass in sequence (400-step episodes); the paper selects every M = 100
iterations there. Everything else — data policy, embedding model, population, DPP selection and
mutation, run directory and resume — is the POINT recipe's; MAZE's own defaults live in its task
(``torchrl_htse.tasks.MAZE.defaults``).

    python recipes/htse_maze.py --help
    python recipes/htse_maze.py --resume runs/htse_maze-<time>
"""

from __future__ import annotations

from dataclasses import dataclass

from htse_point import main

from torchrl_htse.experiment import parse_config
from torchrl_htse.htse import HTSEConfig


@dataclass
class Config(HTSEConfig):
    """HTSE with MAZE as the default task (N = 10, K = 5, M = 100, T = 50, d = 8)."""

    env: str = "maze"
    """task (default maze; any task of htse_point.py)"""


if __name__ == "__main__":
    main(parse_config(Config))
