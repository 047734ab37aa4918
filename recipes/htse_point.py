"""HTSE on POINT: hierarchical trajectory-space exploration (paper Sec. III, Fig. 1-2).

1. a novelty-seeking data policy fills a trajectory dataset;
2. a trajectory VAE with a contrastive constraint and a z-aligned policy are trained on it (Eq. 2-5);
3. N agents start as the z-aligned policy, each with its own z_i ~ N(0, I);
4. all agents train for return with PPO; every M iterations a DPP over (return, trajectory embedding)
   keeps K of them and mutates the others: new z, fresh critic and optimiser (Eq. 6-9).

    python recipes/htse_point.py --help
    python recipes/htse_point.py --iterations 100
    python recipes/htse_point.py --env gym:PointMaze_UMaze-v3 --position-key achieved_goal --success-key success
    python recipes/htse_point.py --resume runs/htse_point-<time>

``--env`` is any task: point (the default), maze, intersection, one registered with
``torchrl_htse.tasks.register_task``, or ``gym:<gymnasium id>``; each task brings its own defaults
(``Task.defaults``), and flags override them. ``htse_maze.py`` and ``htse_intersection.py`` are this recipe
with another default task.

Writes ``runs/htse_<task>-<time>/``: config.json, data.csv, embedding.csv, metrics.csv (per
iteration), eval.csv (per evaluation), selections.json/.csv, checkpoints/, figures/, summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_htse.experiment import (
    PopulationReport,
    RecipeRun,
    make_population,
    parse_config,
    seed_everything,
)
from torchrl_htse.htse import HTSEConfig, make_meta_controller, trajectory_embedding_stage


@dataclass
class Config(HTSEConfig):
    """HTSE with the paper's settings (N = 10, K = 5, T = 50, d = 8), POINT as the default task."""


def main(cfg: HTSEConfig) -> dict:
    with RecipeRun(cfg, "htse") as run:
        cfg = run.cfg  # the saved config when resuming
        seed_everything(cfg.seed)
        torch.set_num_threads(1)  # collection: small networks between physics calls, one thread is fastest
        resumed = run.resume_state()

        # 1-2. trajectory data from the novelty-seeking policy, then the embedding model and pi_psi(s, z)
        vae, z_actor = trajectory_embedding_stage(cfg, run)

        # 3. the population: N agents cloned from the z-aligned policy, each with its own z
        population = make_population(
            cfg, [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
        )
        # keeps K by DPP every M iterations (theta, T from cfg) and mutates the rest: new z, fresh critic
        controller = make_meta_controller(cfg, z_actor, vae, population)
        report = PopulationReport(run, cfg.task, eval_seed=cfg.seed + 1, codes=lambda: controller.z)
        # z_1..z_N ~ N(0, I) for a new run (and a checkpoint of iteration 0); a resumed one loads its own
        first = run.restore(
            resumed,
            initialize=controller.initialize,
            population=population,
            controller=controller,
            report=report,
        )

        # 4. train every agent for return; every M iterations select K by DPP and mutate the rest
        for iteration, batch in run.iterations(population.collector, first):
            population.ppo.set_lr(cfg.learning_rate(iteration))  # constant, or annealed (--anneal-lr)
            controller.set_iteration(iteration)  # the hold on kept agents fades with it (--hold-coef)
            with run.timed("update", threads=cfg.training_threads()):  # gradient steps split across cores
                stats = population.ppo.update(batch)
            population.collector.update_policy_weights_()
            run.log(
                iteration,
                {
                    **{f"train/{k}": v.nanmean().item() for k, v in stats.items()},
                    "train/lr": population.ppo.lr,
                },
            )
            if cfg.selects_after(iteration) or cfg.recalls_after(iteration):
                before = report.snapshot(iteration, population.collector)  # the evaluation it selects on
                with run.timed("selection"):
                    # the last one of an elitist run (--final-recall) brings kept agents back, mutating none
                    select = controller.recall if cfg.recalls_after(iteration) else controller.select
                    event = select(iteration, before)
                    report.record_selection(event, controller.events, before)
            evaluation = report.evaluate(iteration, population.collector)
            if evaluation is not None:  # --hold-success: agents at the goal are held to that episode
                controller.observe(iteration, evaluation)
            run.checkpoint(iteration, population=population, controller=controller, report=report)

        summary = report.finish(population.collector, selections=len(controller.events))
        # the policies found, with their codes and selection embeddings: torchrl_htse.zoo
        report.write_zoo(population, z=controller.z, embed=lambda final: controller.embed(final.rollout))
        population.collector.shutdown()
    return summary


if __name__ == "__main__":
    main(parse_config(Config))
