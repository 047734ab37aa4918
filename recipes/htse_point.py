"""HTSE on POINT: hierarchical trajectory-space exploration (paper Sec. III, Fig. 1-2).

1. a novelty-seeking data policy fills a trajectory dataset;
2. a trajectory VAE with a contrastive constraint and a z-aligned policy are trained on it (Eq. 2-5);
3. N agents start as the z-aligned policy with their own z_i ~ N(0, I);
4. all agents train for return with PPO; every M iterations a DPP over (return, trajectory embedding)
   keeps K of them and the others are mutated (new z, fresh critic and optimiser) (Eq. 6-9).

    python recipes/htse_point.py --help
    python recipes/htse_point.py --iterations 100
    python recipes/htse_point.py --resume runs/htse_point-<time>

Writes ``runs/htse_point-<time>/``: config.json, data.csv, embedding.csv, metrics.csv (per
iteration), eval.csv (per evaluation), selections.json, checkpoints/, figures/, summary.json.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
import tyro

from torchrl_htse.plotting import plot_best_trajectories, plot_population_snapshots, plot_reward_curves, save_figure
from torchrl_htse.population import MetaController
from torchrl_htse.trainers import (
    HTSEConfig,
    RecipeRun,
    collect_trajectory_dataset,
    evaluate_population,
    fit_embedding_model,
    make_population,
    seed_everything,
    set_rng_state,
)


@dataclass
class Config(HTSEConfig):
    """HTSE on POINT with the paper's settings (N = 10, K = 5, M = 50, T = 50, d = 8)."""

    env: str = "point"
    """task: point or maze"""
    selection_interval: int = 50
    """M, iterations between selections (paper: 50 on POINT)"""


def main(cfg: Config) -> dict:
    run = RecipeRun(cfg, f"htse_{cfg.env}")
    cfg = run.cfg  # the saved config when resuming
    seed_everything(cfg.seed)
    torch.set_num_threads(1)  # physics threads and small vmapped networks: one torch thread is fastest
    resumed = run.resume_state()
    start = time.perf_counter()

    # 1-2. trajectory data and the embedding model (done once; a resumed run reloads them)
    stage = run.load_stage("embedding_model")
    if stage is None:
        dataset = collect_trajectory_dataset(cfg, run)
        vae, z_actor = fit_embedding_model(cfg, dataset, run)
        run.save_stage("embedding_model", {"vae": vae, "z_actor": z_actor})
    else:
        vae, z_actor = stage["vae"], stage["z_actor"]

    # 3. the population: N agents cloned from the z-aligned policy, each with its own z
    template = z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0]
    population = make_population(cfg, [template] + [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents - 1)])
    controller = MetaController(
        z_actor, vae, population.collector, population.ppo,
        num_keep=cfg.num_keep, interval=cfg.selection_interval, theta=cfg.theta, window=cfg.window,
        route_class=population.collector.eval_env.route_class, eval_seed=cfg.seed + 3,
        generator=torch.Generator().manual_seed(cfg.seed + 4),
    )
    history = {"iterations": [], "returns": [], "snapshots": {}}
    if resumed is None:
        controller.initialize()
        first = 0
    else:
        population.load_state_dict(resumed["population"])
        controller.load_state_dict(resumed["controller"])
        history = resumed["history"]
        set_rng_state(resumed["rng"])
        first = resumed["iteration"]

    # 4. train for return; select and mutate every M iterations
    bar = run.progress(first, cfg.iterations, "3/3 population")
    batches = iter(population.collector)
    for iteration in range(first + 1, cfg.iterations + 1):
        stats = population.ppo.update(next(batches))
        population.collector.update_policy_weights_()
        run.log(iteration, {f"train/{k}": v.nanmean().item() for k, v in stats.items()})
        if iteration % cfg.selection_interval == 0:
            before = evaluate_population(population.collector, seed=cfg.seed + 3)
            event = controller.step(iteration)
            history["snapshots"][iteration] = (before.positions, before.lengths, event.mutated)
            run.write_json("selections.json", [e.to_dict() for e in controller.events])
            run.log(iteration, {"select/log_det": event.log_det, "select/routes_kept": len({event.route_classes[i] for i in event.kept})}, file="selections.csv")
        if iteration % cfg.eval_interval == 0 or iteration == cfg.iterations:
            evaluation = evaluate_population(population.collector, seed=cfg.seed + 1)
            history["iterations"].append(iteration)
            history["returns"].append(evaluation.returns)
            run.log(iteration, {f"eval/{k}": v for k, v in evaluation.metrics.items()} | {f"eval/return_agent{i}": r for i, r in enumerate(evaluation.returns.tolist())}, file="eval.csv")
            bar.set_postfix(median=f"{evaluation.metrics['median_return']:.1f}", routes=evaluation.metrics["routes_successful"], success=f"{evaluation.metrics['success_rate']:.1f}")
        if iteration % cfg.checkpoint_interval == 0 or iteration == cfg.iterations:
            run.save({"iteration": iteration, "population": population.state_dict(), "controller": controller.state_dict(), "history": history})
        bar.update(1)
    bar.close()
    population.collector.shutdown()

    # figures and summary
    layout = population.collector.eval_env.layout
    final = evaluate_population(population.collector, seed=cfg.seed + 1)
    save_figure(plot_best_trajectories(layout, final.positions, final.returns, k=5, lengths=final.lengths), run.figure_path("best_trajectories.png"))
    if history["iterations"]:
        mutations = [(e.iteration, e.mutated) for e in controller.events]
        save_figure(plot_reward_curves(torch.tensor(history["iterations"]), torch.stack(history["returns"]), mutations=mutations, signed_log_scale=True), run.figure_path("reward_curves.png"))
    if history["snapshots"]:
        chosen = sorted(history["snapshots"])[-2:]
        snaps = {f"iteration {i} (mutated {history['snapshots'][i][2]})": history["snapshots"][i][0] for i in chosen}
        save_figure(plot_population_snapshots(layout, snaps), run.figure_path("selection_snapshots.png"))
    summary = {"final": final.metrics, "routes": [population.collector.eval_env.routes[c] for c in final.route_classes.tolist()],
               "selections": len(controller.events), "wall_time_s": time.perf_counter() - start, "run_dir": str(run.path)}
    run.write_json("summary.json", summary)
    run.close()
    print(f"median return {final.metrics['median_return']:.1f}, success {final.metrics['success_rate']:.2f}, "
          f"routes among successful agents {final.metrics['routes_successful']}; run directory: {run.path}")
    return summary


if __name__ == "__main__":
    main(tyro.cli(Config))
