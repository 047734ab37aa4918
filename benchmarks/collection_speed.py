"""PopulationCollector's frames per second against the environment's own step rate, at the recipes' shapes.

For N in {10, 20} agents with E = 16 environments each (``HTSEConfig.for_task("point")``, T = 100 steps
per batch), taking turns in every round:

* collector: one batch of :func:`~torchrl_htse.experiment.make_population`'s collector (the recipes'
  TanhNormal MLP (64, 64) actor, one batched policy call per step for all agents);
* env: the same environment (POINT ``[N, E]`` with TorchRL's ``RewardSum``, as the recipes build it)
  stepped ``T`` times with random actions (``env.rollout`` without a policy).

The collector cannot outrun the environment; the share it reaches is the cost of the policy and of
the collection around it (goal: at least 60 %). Each figure is the best of ``--repeats`` timings
after a warm-up. Prints a table and writes ``benchmarks/results/collection_speed.json``.
Run: ``python benchmarks/collection_speed.py`` (under a minute on two cores).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from _results import write_results
from _timing import interleaved_best_seconds
from torchrl.envs import RewardSum

from torchrl_htse.experiment import make_population
from torchrl_htse.htse import HTSEConfig

RESULTS = Path(__file__).parent / "results" / "collection_speed.json"


def measure(num_agents: int, envs: int, steps: int, repeats: int) -> dict:
    """One row: the collector's and the bare environment's frames per second at ``[num_agents, envs]``."""
    torch.manual_seed(0)
    cfg = HTSEConfig.for_task("point", num_agents=num_agents, envs_per_agent=envs, steps_per_iteration=steps)
    population = make_population(cfg)
    batches = iter(population.collector)
    env = cfg.task.build((num_agents, envs), seed=cfg.seed).append_transform(RewardSum())
    torch.set_num_threads(1)
    best = interleaved_best_seconds(
        {
            "collector": lambda: next(batches),
            "env": lambda: env.rollout(steps, break_when_any_done=False),
        },
        repeats,
    )
    population.collector.shutdown()
    env.close()
    torch.set_num_threads(1)  # TorchRL resets it when a collector stops
    frames = num_agents * envs * steps
    return {
        "num_agents": num_agents,
        "envs_per_agent": envs,
        "steps": steps,
        "collector_fps": frames / best["collector"],
        "env_fps": frames / best["env"],
        "collector_ms_per_step": 1e3 * best["collector"] / steps,
        "env_ms_per_step": 1e3 * best["env"] / steps,
        "share_of_env": best["env"] / best["collector"],
    }


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 20], help="population sizes N")
    parser.add_argument("--envs", type=int, default=16, help="environments per agent E")
    parser.add_argument("--steps", type=int, default=100, help="steps per collected batch T")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per figure (best of)")
    parser.add_argument("--output", type=Path, default=RESULTS, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="smoke run: N = 2, 10 steps, one repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.agents, args.steps, args.repeats = [2], 10, 1
    torch.set_num_threads(1)
    rows = []
    print(
        f"{'N':>3} {'E':>3} | {'collector fps':>13} {'env fps':>9} | {'ms/step':>7} {'env ms':>7} | {'share':>6}"
    )
    for n in args.agents:
        row = measure(n, args.envs, args.steps, args.repeats)
        rows.append(row)
        print(
            f"{n:>3} {args.envs:>3} | {row['collector_fps']:>13.0f} {row['env_fps']:>9.0f} | "
            f"{row['collector_ms_per_step']:>7.2f} {row['env_ms_per_step']:>7.2f} | {row['share_of_env']:>6.0%}",
            flush=True,
        )
    write_results(
        args.output,
        "collection_speed",
        rows,
        goal="collector_fps / env_fps >= 0.6",
        statistic="best of repeats, interleaved",
        repeats=args.repeats,
        recipe="HTSEConfig.for_task('point') with make_policy_nets agents",
    )
    return rows


if __name__ == "__main__":
    main()
