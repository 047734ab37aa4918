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

import torch
import tyro
from htse_point import Config as PointConfig

from torchrl_htse.population import MetaController
from torchrl_htse.trainers import (
    PopulationReport,
    RecipeRun,
    make_population,
    seed_everything,
    trajectory_embedding_stage,
)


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


def main(cfg: Config) -> dict:
    if cfg.env != "intersection":
        raise ValueError(
            f"env must be 'intersection' here (htse_point.py runs point and maze), got {cfg.env!r}"
        )
    run = RecipeRun(cfg, "htse_intersection")
    cfg = run.cfg  # the saved config when resuming
    seed_everything(cfg.seed)
    torch.set_num_threads(1)  # SUMO and small vmapped networks: one torch thread is fastest
    resumed = run.resume_state()

    # 1-2. trajectory data from the novelty-seeking policy, then the embedding model and pi_psi(s, z)
    vae, z_actor = trajectory_embedding_stage(cfg, run)

    # 3. the population: N agents cloned from the z-aligned policy, each with its own z
    population = make_population(
        cfg, [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
    )
    controller = MetaController(  # no route_class: styles need the rollout; the report records them
        z_actor,
        vae,
        population.collector,
        population.ppo,
        num_keep=cfg.num_keep,
        interval=cfg.selection_interval,
        theta=cfg.theta,
        window=cfg.window,
        eval_seed=cfg.seed + 1,
        generator=torch.Generator().manual_seed(cfg.seed + 4),
        exploration_scale=cfg.exploration_scale,
    )
    report = PopulationReport(run, population.collector.eval_env, eval_seed=cfg.seed + 1)
    first = run.restore(resumed, population=population, controller=controller, report=report)
    if resumed is None:
        controller.initialize()  # z_1..z_N ~ N(0, I)

    # 4. train every agent for return; every M iterations select K by DPP and mutate the rest
    for iteration, batch in run.iterations(population.collector, first):
        stats = population.ppo.update(batch)
        population.collector.update_policy_weights_()
        run.log(iteration, {f"train/{k}": v.nanmean().item() for k, v in stats.items()})
        if iteration % cfg.selection_interval == 0 and iteration < cfg.iterations:  # keep the last population
            before = report.snapshot(iteration, population.collector)
            event = controller.select_and_mutate(iteration, before.rollout)
            styles = {f"select/{k}": v for k, v in before.metrics.items() if k.startswith("style_")}
            events = [e.to_dict() for e in controller.events]
            report.record_selection(
                iteration, event.kept, event.mutated, events, **{"select/log_det": event.log_det}, **styles
            )
        report.evaluate(iteration, population.collector)
        run.checkpoint(iteration, population=population, controller=controller, report=report)

    summary = report.finish(population.collector, selections=len(controller.events))
    population.collector.shutdown()
    run.close()
    return summary


if __name__ == "__main__":
    main(tyro.cli(Config))
