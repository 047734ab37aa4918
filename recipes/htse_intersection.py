"""HTSE on the intersection (paper's HIWAY task, here on SUMO): find several driving styles that cross safely.

The algorithm of ``htse_point.py`` on :class:`~torchrl_htse.envs.IntersectionEnv`, with the paper's
settings for this task (T = 30 steps of 0.3 s per embedding window, M = 50):

1. a novelty-seeking data policy fills a trajectory dataset;
2. a trajectory VAE with a contrastive constraint and a z-aligned policy are trained on it (Eq. 2-5);
3. N agents start as the z-aligned policy, each with its own z_i ~ N(0, I);
4. all agents train for return with PPO; every M iterations a DPP over (return, trajectory embedding)
   keeps K of them and mutates the others: new z, fresh critic and optimiser (Eq. 6-9).

Agents are graded by driving style (rush ahead of the crossing car, wait and let it pass, cruise
behind it, collision, stall), success (goal reached without collision) and collision rate.
libsumo runs one simulation per process: the population's collection holds this process's one, and
the evaluation environment runs in a worker process (the task says so:
``torchrl_htse.tasks.INTERSECTION.one_simulation_per_process``); its settings live in its task.

    python recipes/htse_intersection.py --help
    python recipes/htse_intersection.py --iterations 100
    python recipes/htse_intersection.py --resume runs/htse_intersection-<time>

Writes ``runs/htse_intersection-<time>/``: config.json, data.csv, embedding.csv, metrics.csv (per
iteration), eval.csv (per evaluation, with ``eval/collision_rate`` and ``eval/style_<name>``),
selections.json/.csv (with the styles just before each selection), checkpoints/, figures/
(reward_curves.png, speeds.png: speed against time of the best agents, paper Fig. 3c;
style_<name>.png: the best agent of each driving style, Fig. 5), summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

from htse_point import main

from torchrl_htse.experiment import parse_config
from torchrl_htse.htse import HTSEConfig


@dataclass
class Config(HTSEConfig):
    """HTSE with the intersection as the default task (N = 10, K = 5, M = 50, T = 30, d = 8)."""

    env: str = "intersection"
    """task (default intersection; any task of htse_point.py)"""


if __name__ == "__main__":
    main(parse_config(Config))
