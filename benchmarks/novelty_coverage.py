"""Coverage of POINT by the novelty-seeking data policy against a random policy, at the same frame budget.

Both fill a :class:`~torchrl_htse.data.TrajectoryDataset` (T = 50) from ``--envs`` copies of
:class:`~torchrl_htse.envs.PointEnv`, 200-step episodes, for ``--iterations`` rollouts each:

* novelty: :class:`~torchrl_htse.data.NoveltySearchPolicy`, with and without ``within_batch``;
* random: uniform random actions.

Reports the share of a 20 x 20 grid over the arena that the visited positions touch, and how many
episodes got past the wall above and below (:func:`~torchrl_htse.envs.point_route_class`). Prints a
table and writes ``benchmarks/results/novelty_coverage.json``. Run: ``python benchmarks/novelty_coverage.py``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _results import write_results

from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset
from torchrl_htse.envs import POINT_LAYOUT, POINT_ROUTES, PointEnv, point_route_class
from torchrl_htse.metrics import grid_cells

RESULTS = Path(__file__).parent / "results" / "novelty_coverage.json"
CELLS = (20, 20)


def coverage(positions: torch.Tensor) -> float:
    cells = grid_cells(positions.reshape(-1, 2), POINT_LAYOUT.arena, CELLS)
    return cells.unique().numel() / (CELLS[0] * CELLS[1])


def summary(name: str, episodes: torch.Tensor, seconds: float) -> dict:
    routes = torch.bincount(point_route_class(episodes), minlength=len(POINT_ROUTES)).tolist()
    return {
        "policy": name,
        "frames": episodes.shape[0] * episodes.shape[1],
        "coverage": coverage(episodes),
        "episodes": episodes.shape[0],
        "episode_routes": dict(zip(POINT_ROUTES, routes)),
        "seconds": seconds,
    }


def run_novelty(envs: int, iterations: int, seed: int, within_batch: bool) -> dict:
    torch.manual_seed(seed)
    dataset = TrajectoryDataset(window=50, capacity=1_000_000)
    policy = NoveltySearchPolicy(
        PointEnv(envs, seed=seed),
        dataset,
        rollout_steps=POINT_LAYOUT.max_steps,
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
    return summary(name, torch.cat(episodes), time.perf_counter() - start)


def run_random(envs: int, iterations: int, seed: int) -> dict:
    torch.manual_seed(seed)
    env = PointEnv(envs, seed=seed)
    start = time.perf_counter()
    episodes = [
        env.rollout(POINT_LAYOUT.max_steps, break_when_any_done=False)["position"] for _ in range(iterations)
    ]
    return summary("random", torch.cat(episodes), time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=100, help="rollouts of --envs x 200 steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)

    rows = [
        run_novelty(args.envs, args.iterations, args.seed, within_batch=True),
        run_novelty(args.envs, args.iterations, args.seed, within_batch=False),
        run_random(args.envs, args.iterations, args.seed),
    ]
    print(f"POINT, {args.envs} envs x {args.iterations} rollouts of 200 steps, grid {CELLS[0]}x{CELLS[1]}")
    print(f"{'policy':>24} {'frames':>8} {'coverage':>9} {'above':>6} {'below':>6} {'seconds':>8}")
    for row in rows:
        routes = row["episode_routes"]
        print(
            f"{row['policy']:>24} {row['frames']:>8} {row['coverage']:>9.3f} {routes['above']:>6} "
            f"{routes['below']:>6} {row['seconds']:>8.1f}"
        )
    write_results(
        args.out,
        "novelty_coverage",
        rows,
        envs=args.envs,
        iterations=args.iterations,
        seed=args.seed,
        grid=list(CELLS),
    )


if __name__ == "__main__":
    main()
