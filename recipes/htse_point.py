"""HTSE on POINT: hierarchical trajectory-space exploration (paper Sec. III, Fig. 1-2).

1. a novelty-seeking data policy fills a trajectory dataset;
2. a trajectory VAE with a contrastive constraint and a z-aligned policy are trained on it (Eq. 2-5);
3. N agents start as the z-aligned policy, each with its own z_i ~ N(0, I);
4. all agents train for return with PPO; every M iterations a DPP over (return, trajectory embedding)
   keeps K of them and mutates the others: new z, fresh critic and optimiser (Eq. 6-9).

    python recipes/htse_point.py --help
    python recipes/htse_point.py --iterations 100
    python recipes/htse_point.py --resume runs/htse_point-<time>

``htse_maze.py`` and ``htse_intersection.py`` run this ``main`` with their tasks' settings.

Writes ``runs/htse_point-<time>/``: config.json, data.csv, embedding.csv, metrics.csv (per
iteration), eval.csv (per evaluation), selections.json/.csv, checkpoints/, figures/, summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import tyro

from torchrl_htse.trainers import (
    HTSEConfig,
    PopulationReport,
    RecipeRun,
    make_meta_controller,
    make_population,
    seed_everything,
    trajectory_embedding_stage,
)


@dataclass
class Config(HTSEConfig):
    """HTSE on POINT with the paper's settings (N = 10, K = 5, M = 50, T = 50, d = 8)."""

    env: str = "point"
    """task: point or maze"""
    selection_interval: int = 50
    """M, iterations between selections (paper: 50 on POINT)"""
    steps_per_iteration: int = 100
    """environment steps per environment per PPO iteration (half an episode: more, shorter iterations
    give more selections, and so more fresh agents, for the same frames)"""
    iterations: int = 700
    """PPO iterations of the population (about 10 minutes on 2 cores; agents at the goal stop rising
    after about 300 iterations, see the README)"""
    eval_interval: int = 25
    """iterations between deterministic evaluations of all agents"""
    checkpoint_interval: int = 25
    """iterations between checkpoints"""
    final_iterations: int | None = None
    """iterations at the end with no selection; None: one interval M, so the agents mutated last train
    over M iterations (100 with the defaults) and the final population is not half fresh agents
    (0: select every M iterations up to the end, as the paper does)"""
    gae_lambda: float = 1.0
    """GAE lambda: 1 takes advantages from sampled returns, with the critic only as baseline; every
    selection gives half the agents a fresh critic, and with 0.95 its early guesses pulled fresh
    agents to the wall (see the README)"""
    exploration_scale: float = 1.0
    """initial action-noise scale (pre-tanh) of every new agent: behaviour cloning fits the mean only;
    1.0 is the data policy's initial scale"""


def main(cfg: Config) -> dict:
    run = RecipeRun(cfg, f"htse_{cfg.env}")
    cfg = run.cfg  # the saved config when resuming
    seed_everything(cfg.seed)
    torch.set_num_threads(1)  # physics threads and small vmapped networks: one torch thread is fastest
    resumed = run.resume_state()

    # 1-2. trajectory data from the novelty-seeking policy, then the embedding model and pi_psi(s, z)
    vae, z_actor = trajectory_embedding_stage(cfg, run)

    # 3. the population: N agents cloned from the z-aligned policy, each with its own z
    population = make_population(
        cfg, [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
    )
    # keeps K by DPP every M iterations (theta, T from cfg) and mutates the rest: new z, fresh critic
    controller = make_meta_controller(cfg, z_actor, vae, population, exploration_scale=cfg.exploration_scale)
    report = PopulationReport(run, population.collector.eval_env, eval_seed=cfg.seed + 1)
    first = run.restore(resumed, population=population, controller=controller, report=report)
    if resumed is None:
        controller.initialize()  # z_1..z_N ~ N(0, I)

    # 4. train every agent for return; every M iterations select K by DPP and mutate the rest
    for iteration, batch in run.iterations(population.collector, first):
        stats = population.ppo.update(batch)
        population.collector.update_policy_weights_()
        run.log(iteration, {f"train/{k}": v.nanmean().item() for k, v in stats.items()})
        if cfg.selects_after(iteration):
            before = report.snapshot(iteration, population.collector)
            event = controller.select_and_mutate(iteration, before.rollout, before.route_classes)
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
