"""Frames per second of the locomotion tasks, five ways, at the population's batch (N agents x E envs).

For each task (ant_omni, walker2d_uni, halfcheetah_uni, antmaze) at ``[N, E]`` (default 10 x 8, the
tasks' recipe default), taking turns in every round, ``--steps`` steps per timed call:

* ``rollout``: the raw native ``mujoco.rollout`` call on the task's own model (:class:`BatchedRollout`,
  random controls): the physics alone, the ceiling;
* ``env``: :class:`~torchrl_htse.envs.LocomotionEnv` stepped by TorchRL with random actions (``env.rollout``);
* ``collector``: one batch of the recipes' population collector (``make_population``: one batched policy
  call per step for all agents, partial resets, episode statistics);
* ``torchrl_custom``: TorchRL's own ``torchrl.envs.custom.mujoco`` env (``AntEnv`` / ``Walker2dEnv``,
  ``backend="mujoco"``, ``parallel=False``: a ``SerialEnv`` of single MuJoCo envs), same batch;
* ``envpool``: envpool's ``Ant-v5`` / ``Walker2d-v5`` / ``HalfCheetah-v5`` (one thread, its numpy API:
  TorchRL 0.15's ``MultiThreadedEnv`` needs the old ``gym`` package and cannot convert envpool's gymnasium
  spaces), where envpool is installed (``pip install envpool``; it is not a dependency);
* ``gym_serial``: gymnasium's own v5 env in TorchRL's ``GymEnv``, a ``SerialEnv`` of N x E, the floor.

Goal (issue 33): the collector at >= 0.5 of ``rollout``'s frames per second. Each figure is the best of
``--repeats`` interleaved timings after a warm-up. Prints a table and writes
``benchmarks/results/locomotion_speed.json``. Run: ``python benchmarks/locomotion_speed.py`` (a few
minutes on two cores; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import importlib.util
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from _results import measured_commit, write_results
from _timing import interleaved_best_seconds

from torchrl_htse.envs import ANTMAZE_LAYOUT, LOCOMOTION_SPECS, BatchedRollout, LocomotionEnv, robot_model
from torchrl_htse.experiment import make_population
from torchrl_htse.htse import HTSEConfig

RESULTS = Path(__file__).parent / "results" / "locomotion_speed.json"
#: gymnasium's and envpool's id of each task's robot, and TorchRL's custom env class where it has one.
GYMNASIUM_IDS = {"ant": "Ant-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}
TORCHRL_CUSTOM = {"ant": "AntEnv", "walker2d": "Walker2dEnv"}
WAYS = ("rollout", "env", "collector", "torchrl_custom", "envpool", "gym_serial")


def raw_rollout(task: str, batch: int, steps: int) -> Callable[[], None]:
    """``steps`` native rollout calls on the task's model at ``batch`` copies, random controls."""
    spec = LOCOMOTION_SPECS[task]
    walls = ANTMAZE_LAYOUT.boundary_walls(2.0) + ANTMAZE_LAYOUT.walls if spec.layout is not None else ()
    physics = BatchedRollout(robot_model(spec.robot, walls), batch, spec.robot.frame_skip)
    rng = np.random.default_rng(0)
    controls = rng.uniform(-1.0, 1.0, (steps, batch, 1, physics.model.nu))

    def run() -> None:
        physics.state[:] = physics.initial_state  # start standing, as every episode does
        for t in range(steps):
            physics.control[:] = controls[t]
            physics.advance()

    return run


def torchrl_custom(robot: str, batch: int, steps: int) -> Callable[[], object] | None:
    if robot not in TORCHRL_CUSTOM:
        return None
    from torchrl.envs.custom import mujoco as custom

    env = getattr(custom, TORCHRL_CUSTOM[robot])(backend="mujoco", num_envs=batch, parallel=False)
    env.reset()
    return lambda: env.rollout(steps, break_when_any_done=False)


def envpool_env(robot: str, batch: int, steps: int) -> Callable[[], None] | None:
    if importlib.util.find_spec("envpool") is None:
        return None
    import envpool

    env = envpool.make_gymnasium(GYMNASIUM_IDS[robot], num_envs=batch, batch_size=batch, num_threads=1)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps, batch, env.action_space.shape[0]))
    actions = actions.astype(np.float32)

    def run() -> None:
        for t in range(steps):
            env.step(actions[t])

    return run


def gym_serial(robot: str, batch: int, steps: int) -> Callable[[], object]:
    from functools import partial

    from torchrl.envs import GymEnv, SerialEnv

    env = SerialEnv(batch, partial(GymEnv, GYMNASIUM_IDS[robot]))
    env.reset()
    return lambda: env.rollout(steps, break_when_any_done=False)


def measure(task: str, num_agents: int, envs: int, steps: int, repeats: int, ways: tuple[str, ...]) -> dict:
    """One row: frames per second of each way at ``[num_agents, envs]``."""
    torch.manual_seed(0)
    spec, batch = LOCOMOTION_SPECS[task], num_agents * envs
    robot = spec.robot.name
    fns: dict[str, Callable[[], object]] = {}
    closers = []
    if "rollout" in ways:
        fns["rollout"] = raw_rollout(task, batch, steps)
    if "env" in ways:
        env = LocomotionEnv(spec, (num_agents, envs), seed=0)
        env.reset()
        fns["env"] = lambda: env.rollout(steps, break_when_any_done=False)
        closers.append(env.close)
    if "collector" in ways:
        cfg = HTSEConfig.for_task(task, num_agents=num_agents, envs_per_agent=envs, steps_per_iteration=steps)
        population = make_population(cfg)
        batches = iter(population.collector)
        fns["collector"] = lambda: next(batches)
        closers.append(population.collector.shutdown)
    if "torchrl_custom" in ways and (fn := torchrl_custom(robot, batch, steps)) is not None:
        fns["torchrl_custom"] = fn
    if "envpool" in ways and (fn := envpool_env(robot, batch, steps)) is not None:
        fns["envpool"] = fn
    if "gym_serial" in ways and spec.layout is None:  # gymnasium has no ant in this maze
        fns["gym_serial"] = gym_serial(robot, batch, steps)
    torch.set_num_threads(1)
    best = interleaved_best_seconds(fns, repeats)
    for close in closers:
        close()
    torch.set_num_threads(1)  # TorchRL resets it when a collector stops
    frames = batch * steps
    row: dict = {"task": task, "num_agents": num_agents, "envs_per_agent": envs, "steps": steps}
    for way in WAYS:
        row[f"{way}_fps"] = frames / best[way] if way in best else None
    if "rollout" in best:
        for way in WAYS[1:]:
            if way in best:
                row[f"{way}_share_of_rollout"] = best["rollout"] / best[way]
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(LOCOMOTION_SPECS), choices=list(LOCOMOTION_SPECS))
    parser.add_argument("--agents", type=int, default=10, help="population size N")
    parser.add_argument("--envs", type=int, default=8, help="environments per agent E")
    parser.add_argument("--steps", type=int, default=50, help="steps per timed call")
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds per figure (best of)")
    parser.add_argument("--ways", nargs="+", default=list(WAYS), choices=WAYS, help="which ways to time")
    parser.add_argument("--output", type=Path, default=RESULTS, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="smoke run: N = 2, E = 2, 5 steps, one repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.agents, args.envs, args.steps, args.repeats = 2, 2, 5, 1
    torch.set_num_threads(1)
    rows = []
    print(f"{'task':>16} | " + " ".join(f"{w:>14}" for w in WAYS) + " | collector/rollout")
    for task in args.tasks:
        row = measure(task, args.agents, args.envs, args.steps, args.repeats, tuple(args.ways))
        rows.append(row)
        cells = " ".join(f"{row[f'{w}_fps']:>14.0f}" if row[f"{w}_fps"] else f"{'-':>14}" for w in WAYS)
        share = row.get("collector_share_of_rollout")
        print(f"{task:>16} | {cells} | {share:.0%}" if share else f"{task:>16} | {cells} |", flush=True)
    write_results(
        args.output,
        "locomotion_speed",
        rows,
        commit=measured_commit(["torchrl_htse/envs", "torchrl_htse/collectors", "torchrl_htse/experiment"]),
        goal="collector_fps / rollout_fps >= 0.5 at the population's batch",
        statistic="best of repeats, interleaved; frames per second",
        repeats=args.repeats,
        envpool=importlib.util.find_spec("envpool") is not None,
    )
    return rows


if __name__ == "__main__":
    main()
