"""Coverage of a navigation task by the novelty-seeking data policy against a random policy, at the same frame budget.

Each fills a :class:`~torchrl_htse.data.TrajectoryDataset` (T = 50) from ``--envs`` copies of the task's
environment (``--env point``, 200-step episodes, or ``--env maze``, 400 steps), for ``--iterations``
rollouts each:

* novelty: :class:`~torchrl_htse.data.NoveltySearchPolicy`, with and without ``within_batch``;
* random: uniform random actions.

Reports the share of a 20 x 20 grid over the arena that the visited positions touch, and how many
episodes took each route (the env's ``route_class``: POINT above / below the wall, MAZE the gaps). Prints a
table and writes ``benchmarks/results/novelty_coverage.json`` (``novelty_coverage_<env>.json`` for another
task). Run: ``python benchmarks/novelty_coverage.py [--env maze] [--policies novelty random]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _results import write_results

from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset
from torchrl_htse.metrics import grid_cells
from torchrl_htse.tasks import get_task

RESULTS = Path(__file__).parent / "results" / "novelty_coverage.json"
CELLS = (20, 20)


def coverage(positions: torch.Tensor, arena: tuple[float, float, float, float]) -> float:
    cells = grid_cells(positions.reshape(-1, 2), arena, CELLS)
    return cells.unique().numel() / (CELLS[0] * CELLS[1])


def summary(name: str, env, episodes: torch.Tensor, seconds: float) -> dict:
    routes = torch.bincount(env.route_class(episodes), minlength=len(env.routes)).tolist()
    return {
        "policy": name,
        "frames": episodes.shape[0] * episodes.shape[1],
        "coverage": coverage(episodes, env.layout.arena),
        "episodes": episodes.shape[0],
        "episode_routes": {route: count for route, count in zip(env.routes, routes) if count},
        "seconds": seconds,
    }


def run_novelty(task_name: str, envs: int, iterations: int, seed: int, within_batch: bool) -> dict:
    torch.manual_seed(seed)
    task = get_task(task_name)
    env = task.build((envs,), seed)
    dataset = TrajectoryDataset(window=50, capacity=1_000_000)
    policy = NoveltySearchPolicy(
        env,
        dataset,
        rollout_steps=task.max_steps,
        lr=1e-3,
        entropy_coef=1e-2,
        minibatch_size=512,
        within_batch=within_batch,
    )
    start, episodes = time.perf_counter(), []
    for _ in range(iterations):
        policy.step()
        episodes.append(policy.last_rollout["position"])
    name = "novelty (within batch)" if within_batch else "novelty (dataset only)"
    return summary(name, env, torch.cat(episodes), time.perf_counter() - start)


def run_random(task_name: str, envs: int, iterations: int, seed: int) -> dict:
    torch.manual_seed(seed)
    task = get_task(task_name)
    env = task.build((envs,), seed)
    start = time.perf_counter()
    episodes = [env.rollout(task.max_steps, break_when_any_done=False)["position"] for _ in range(iterations)]
    return summary("random", env, torch.cat(episodes), time.perf_counter() - start)


#: what ``--policies`` names
POLICIES = ("novelty", "novelty-dataset", "random")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="point", help="a navigation task: point or maze")
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=100, help="rollouts of --envs x max_steps steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    parser.add_argument(
        "--out", type=Path, default=None, help="default: benchmarks/results/novelty_coverage[_<env>].json"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = args.out or (
        RESULTS if args.env == "point" else RESULTS.with_name(f"novelty_coverage_{args.env}.json")
    )
    run = {
        "novelty": lambda: run_novelty(args.env, args.envs, args.iterations, args.seed, within_batch=True),
        "novelty-dataset": lambda: run_novelty(
            args.env, args.envs, args.iterations, args.seed, within_batch=False
        ),
        "random": lambda: run_random(args.env, args.envs, args.iterations, args.seed),
    }
    rows = [run[name]() for name in args.policies]
    steps = get_task(args.env).max_steps
    print(
        f"{args.env}, {args.envs} envs x {args.iterations} rollouts of {steps} steps, grid {CELLS[0]}x{CELLS[1]}"
    )
    for row in rows:
        print(
            f"{row['policy']:>24} {row['frames']:>8} coverage {row['coverage']:.3f} routes {row['episode_routes']} "
            f"{row['seconds']:.1f} s"
        )
    write_results(
        out,
        "novelty_coverage",
        rows,
        env=args.env,
        envs=args.envs,
        iterations=args.iterations,
        seed=args.seed,
        grid=list(CELLS),
    )


if __name__ == "__main__":
    main()
