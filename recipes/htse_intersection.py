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
the evaluation environment runs in a worker process (see :func:`torchrl_htse.trainers.make_task_env`).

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

import tyro
from htse_point import Config as PointConfig
from htse_point import main


@dataclass
class Config(PointConfig):
    """HTSE on the intersection with the paper's settings (N = 10, K = 5, M = 50, T = 30, d = 8)."""

    env: str = "intersection"
    """task (the intersection; see htse_point.py for point and maze)"""
    window: int = 30
    """T, steps of a trajectory window of the embedding model (paper: 30 on HIWAY; 9 s here)"""
    selection_interval: int = 50
    """M, iterations between selections (paper: 50)"""
    steps_per_iteration: int = 160
    """environment steps per environment per PPO iteration (two 80-step episodes)"""
    data_frames: int = 160_000
    """frames the data policy collects into the trajectory dataset"""
    iterations: int = 300
    """PPO iterations of the population"""
    eval_interval: int = 10
    """iterations between deterministic evaluations of all agents"""
    checkpoint_interval: int = 10
    """iterations between checkpoints"""
    exploration_scale: float = 0.3
    """initial action-noise scale (pre-tanh) of every new agent (behaviour cloning fits the mean only)"""
    gae_lambda: float = 0.95
    """GAE lambda (the setting the intersection's results were measured with; POINT uses 1.0)"""
    final_iterations: int | None = 0
    """iterations at the end with no selection (0, as the intersection's results were measured)"""

    def validate(self) -> None:
        super().validate()
        if self.env != "intersection":
            raise ValueError(
                f"env must be 'intersection' here (htse_point.py runs point and maze), got {self.env!r}"
            )


if __name__ == "__main__":
    main(tyro.cli(Config))
