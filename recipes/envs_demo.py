"""Tour of the POINT and MAZE tasks: scripted routes and random walkers, with a run directory.

Rolls out, in one batched environment each, the straight-at-goal policy (trapped by the walls),
scripted routes round the walls, and random walkers; writes ``runs/envs_demo-<time>/`` with the
config, one metrics row per trajectory group, a figure of the trajectories over each layout and a
``summary.json``; prints the route classes found and the environment throughput.

    python recipes/envs_demo.py --help
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro
from tqdm import tqdm

from torchrl_htse.envs import MAZE_LAYOUT, POINT_LAYOUT, MazeEnv, PointEnv, waypoint_rollout
from torchrl_htse.experiment import RunDirectory
from torchrl_htse.plotting import plot_trajectories, save_figure


@dataclass
class Config:
    random_walkers: int = 256
    """number of random-action copies rolled out per task"""
    seed: int = 0
    """seed of the start positions and the random actions"""
    runs: Path = Path("runs")
    """folder under which the run directory is created"""


SCRIPTED = {
    "point": {
        "straight at goal": [list(POINT_LAYOUT.goal)],
        "round above": [[-0.75, 0.7], [0.25, 0.7], list(POINT_LAYOUT.goal)],
        "round below": [[-0.75, -0.7], [0.25, -0.7], list(POINT_LAYOUT.goal)],
    },
    "maze": {
        "straight at goal": [list(MAZE_LAYOUT.goal)],
        **{
            f"gaps x={g1:+.1f},{g2:+.1f},{g3:+.1f}": [
                [g1, 0.8],
                [g1, 1.2],
                [g2, 1.8],
                [g2, 2.2],
                [g3, 2.8],
                [g3, 3.2],
                list(MAZE_LAYOUT.goal),
            ]
            for g1, g2, g3 in [(0.0, 1.5, 0.6), (-1.2, -1.5, -0.6), (1.2, 1.5, -0.6)]
        },
    },
}
ENVS = {"point": (PointEnv, POINT_LAYOUT), "maze": (MazeEnv, MAZE_LAYOUT)}


def episode_return(td) -> torch.Tensor:
    """Sum of rewards up to and including the first done step, per copy."""
    done = td["next", "done"]
    alive = ~(done.cumsum(-2) - done.int()).bool()
    return (td["next", "reward"] * alive).sum((-2, -1))


def main(cfg: Config) -> None:
    torch.manual_seed(cfg.seed)
    run = RunDirectory(cfg.runs, "envs_demo")
    run.write_config(cfg)
    summary = {}
    jobs = [(task, name, route) for task, routes in SCRIPTED.items() for name, route in routes.items()]
    jobs += [(task, "random walkers", None) for task in ENVS]
    for task, name, route in tqdm(jobs, desc="rollouts"):
        env_cls, layout = ENVS[task]
        n = 8 if route is not None else cfg.random_walkers
        env = env_cls(n, seed=cfg.seed)
        start = time.perf_counter()
        if route is None:
            td = env.rollout(layout.max_steps, break_when_any_done=False)
        else:
            td = waypoint_rollout(env, torch.tensor(route))
        seconds = time.perf_counter() - start
        positions = td["next", "position"]
        classes = env.route_class(positions)
        reached = td["next", "terminated"].any(-2).squeeze(-1)
        row = {
            "task": task,
            "policy": name,
            "copies": n,
            "mean_return": episode_return(td).mean().item(),
            "success_rate": reached.float().mean().item(),
            "routes": len(set(classes.tolist())),
            "frames_per_s": td.numel() / seconds,
        }
        run.log(row)
        summary.setdefault(task, {})[name] = {
            **row,
            "route_names": sorted({env.routes[c] for c in classes.tolist()}),
        }
        shown = positions[: min(n, 16)]
        fig = plot_trajectories(layout, shown, title=f"{task}: {name}")
        save_figure(fig, run.figure_path(f"{task}_{name.replace(' ', '_').replace(',', '_')}.png"))
        env.close()
    run.write_json("summary.json", summary)
    for task, rows in summary.items():
        for name, row in rows.items():
            print(
                f"{task:5s} {name:28s} return {row['mean_return']:9.1f}  success {row['success_rate']:.2f}  "
                f"routes {row['route_names']}"
            )
    print(f"run directory: {run.path}")


if __name__ == "__main__":
    main(tyro.cli(Config))
