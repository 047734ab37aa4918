"""How many fresh HTSE agents get round the POINT wall within one selection interval, by PPO setting.

A fresh agent is what the meta controller makes at a mutation: the z-aligned policy for a new
``z ~ N(0, I)``, with a new critic and a fresh optimiser state. For each ``--gae-lambda`` and each of
``--trials`` seeds (new codes, new environment seeds), this trains a population of N fresh agents with
the POINT recipe's settings for ``--iterations`` PPO iterations (one interval M = 50 by default, no
selection) and counts the agents that a deterministic evaluation finds at the goal every 25 iterations,
with the route they took.

The embedding model (VAE and z-aligned policy) is a run's ``checkpoints/embedding_model.pt``
(``--run-dir``), or is trained first by the recipe's stages 1-2 (about 2 minutes on 2 cores).

    python benchmarks/fresh_agents.py --run-dir runs/htse_point-<time> --gae-lambda 0.95 1.0 --trials 3

Prints a table and writes ``benchmarks/results/fresh_agents.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import torch
from _results import write_results

from torchrl_htse.envs import POINT_ROUTES
from torchrl_htse.experiment import RecipeRun, evaluate_population, make_population, seed_everything
from torchrl_htse.htse import HTSEConfig, make_meta_controller, trajectory_embedding_stage
from torchrl_htse.tasks import POINT


def point_config(**overrides) -> HTSEConfig:
    """The HTSE recipe's config on POINT (the task's defaults), with ``overrides``."""
    return HTSEConfig.for_task(POINT, **overrides)


RESULTS = Path(__file__).parent / "results" / "fresh_agents.json"


def embedding_model(run_dir: Path | None, seed: int):
    """The VAE and z-aligned policy of ``run_dir``, or of a new run of the recipe's stages 1-2."""
    if run_dir is not None:
        path = run_dir / "checkpoints" / "embedding_model.pt"
        if not path.is_file():
            raise SystemExit(f"--run-dir: {path} does not exist (an HTSE run directory is expected)")
        stage = torch.load(path, weights_only=False)
        return stage["vae"], stage["z_actor"]
    with tempfile.TemporaryDirectory() as runs:
        cfg = point_config(seed=seed, runs=Path(runs), progress=False)
        run = RecipeRun(cfg, "embedding")
        model = trajectory_embedding_stage(cfg, run)
        run.close()
        return model


def trial(vae, z_actor, cfg: HTSEConfig, iterations: int, every: int) -> dict:
    """Train N fresh agents for ``iterations`` and grade them every ``every`` iterations."""
    seed_everything(cfg.seed)
    nets = [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
    population = make_population(cfg, nets)
    controller = make_meta_controller(cfg, z_actor, vae, population)
    controller.initialize()
    population.collector.update_policy_weights_()
    at_goal: dict[int, int] = {}
    routes: dict[str, int] = {}
    start = time.perf_counter()
    for iteration, batch in enumerate(population.collector, 1):
        population.ppo.update(batch)
        population.collector.update_policy_weights_()
        if iteration % every == 0 or iteration == iterations:
            graded = evaluate_population(population.collector, POINT, seed=cfg.seed + 1)
            at_goal[iteration] = int(graded.reached_goal.sum())
            if iteration == iterations:
                for route in graded.route_classes[graded.reached_goal].tolist():
                    routes[POINT_ROUTES[route]] = routes.get(POINT_ROUTES[route], 0) + 1
        if iteration == iterations:
            break
    population.collector.shutdown()
    return {"at_goal": at_goal, "routes_at_goal": routes, "seconds": time.perf_counter() - start}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, default=None, help="HTSE run whose embedding model to use")
    parser.add_argument("--gae-lambda", type=float, nargs="+", default=[0.95, 1.0])
    parser.add_argument("--trials", type=int, default=3, help="populations per setting (seeds 0, 1, ...)")
    parser.add_argument("--iterations", type=int, default=50, help="PPO iterations (default: M = 50)")
    parser.add_argument("--every", type=int, default=25, help="iterations between evaluations")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.trials < 1 or args.iterations < 1 or args.every < 1:
        raise SystemExit("--trials, --iterations and --every must be positive")
    torch.set_num_threads(1)
    vae, z_actor = embedding_model(args.run_dir, seed=0)
    rows = []
    for gae_lambda in args.gae_lambda:
        for seed in range(args.trials):
            cfg = dataclasses.replace(point_config(), seed=seed, gae_lambda=gae_lambda)
            cfg.validate()
            row = {
                "gae_lambda": gae_lambda,
                "seed": seed,
                **trial(vae, z_actor, cfg, args.iterations, args.every),
            }
            rows.append(row)
            print(f"lambda {gae_lambda:<5} seed {seed}: at the goal {row['at_goal']} of {cfg.num_agents}, "
                  f"routes {row['routes_at_goal']}, {row['seconds']:.0f} s", flush=True)  # fmt: skip
    print(
        f"\nagents at the goal after {args.iterations} iterations, out of {point_config().num_agents} per trial"
    )
    for gae_lambda in args.gae_lambda:
        mine = [r for r in rows if r["gae_lambda"] == gae_lambda]
        total = sum(r["at_goal"][args.iterations] for r in mine)
        print(f"  gae_lambda {gae_lambda:<5} {total:3d} / {len(mine) * point_config().num_agents}")
    write_results(
        args.out,
        "fresh_agents",
        rows,
        run_dir=None if args.run_dir is None else args.run_dir.name,
        iterations=args.iterations,
        trials=args.trials,
    )


if __name__ == "__main__":
    main()
