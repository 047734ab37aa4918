"""How a population iteration's cost grows with the population, beside the physics and a fused update.

For each task and N in ``--agents`` (default 10, 20, 50, 100) agents, with the recipes' shapes
(``HTSEConfig.for_task(task, num_agents=N)``: E = 16 environments per agent, the task's steps per
iteration, 4 PPO epochs of minibatches of 128 samples per agent), on the baselines' fresh agents
(:func:`~torchrl_htse.experiment.make_policy_nets`):

* ``collect_s``: one batch of the population collector (one vmapped policy call per step, torch on
  one thread as in the recipes);
* ``update_s``: :meth:`~torchrl_htse.population.PopulationPPO.update` on it, on the recipes' training
  threads;
* ``seconds_per_iteration`` = the two together, and ``seconds_per_agent_frame`` = that over N * E * T;
* the floors: ``physics_s``, the task's own batched physics stepped T times with random actions for the
  same N * E copies (raw ``mujoco.rollout`` through the simulator for POINT and MAZE; the environment
  itself for the intersection, whose SUMO step is the simulator), and ``fused_update_s``, the same
  update written directly in torch on stacked weights (``benchmarks/ppo_speed.py``'s reference, written
  for the point-mass tasks' observations: none for the intersection, whose floor is its physics alone).

The goal: time per agent-frame at N = 100 within 1.3x of N = 10. A second table times one gradient step
of the embedding model (batch 128, the recipes' hidden size) against the number of windows in its
dataset, which should not change it. Each figure is the best of ``--repeats`` after a warm-up. Prints the
tables, writes ``benchmarks/results/population_scaling.json`` and the figure ``docs/img/population_scaling.png``.

Run: ``python benchmarks/population_scaling.py`` (about 10 minutes on two cores; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from _results import RESULTS, ROOT, write_results
from ppo_speed import reference_like
from tensordict import TensorDict

from torchrl_htse.data import TrajectoryDataset
from torchrl_htse.experiment import make_population, torch_threads
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss

OUTPUT = RESULTS / "population_scaling.json"
FIGURE = ROOT / "docs" / "img" / "population_scaling.png"  # the performance page shows it


def best_of(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``fn`` over ``repeats`` calls after a warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def in_fresh_process(fn: Callable[..., dict], *args: object) -> dict:
    """``fn(*args)`` in a new process: each row starts clean (and the intersection's SUMO, one a process, too)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def physics_seconds(cfg: HTSEConfig, repeats: int) -> float:
    """T steps of the task's batched physics for N * E copies with random actions: the collector's floor."""
    shape = (cfg.num_agents, cfg.envs_per_agent)
    env = cfg.task.build(shape, seed=0)
    simulator = getattr(env, "simulator", None)
    steps = cfg.steps_per_iteration
    if simulator is not None:  # the point-mass tasks: the native rollout alone, no TorchRL around it
        size = cfg.num_agents * cfg.envs_per_agent
        actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, size, 2))

        def run() -> None:
            for action in actions:
                simulator.step(action)
    else:
        low, high = env.action_spec.space.low, env.action_spec.space.high
        state = {"td": env.reset()}

        def run() -> None:
            td = state["td"]
            for _ in range(steps):
                td.set("action", low + (high - low) * torch.rand(low.shape))
                _, td = env.step_and_maybe_reset(td)
            state["td"] = td

    seconds = best_of(run, repeats)
    env.close()
    return seconds


def iteration_row(task: str, num_agents: int, repeats: int) -> dict:
    """One row: a collection batch and an update at ``num_agents``, and their floors."""
    torch.manual_seed(0)
    torch.set_num_threads(1)  # as in the recipes: one thread beside the physics
    cfg = HTSEConfig.for_task(task, num_agents=num_agents)
    physics_s = physics_seconds(cfg, repeats)  # first: the intersection allows one SUMO simulation a process
    population = make_population(cfg)
    batches = iter(population.collector)
    state = {}

    def collect() -> None:
        torch.set_num_threads(1)
        state["batch"] = next(batches)

    collect_s = best_of(collect, repeats)
    batch = state["batch"]
    batch.names = None
    threads = cfg.training_threads()
    ppo = population.ppo
    with torch_threads(threads):
        update_s = best_of(lambda: ppo.update(batch.clone()), repeats)
        fused_s = fused_update_seconds(cfg, ppo, batch, repeats)
    population.collector.shutdown()
    torch.set_num_threads(1)  # TorchRL raises it when a collector stops
    frames = num_agents * cfg.envs_per_agent * cfg.steps_per_iteration
    seconds = collect_s + update_s
    floor = physics_s + (fused_s or 0.0)
    return {
        "task": task,
        "num_agents": num_agents,
        "envs_per_agent": cfg.envs_per_agent,
        "steps_per_iteration": cfg.steps_per_iteration,
        "train_threads": threads,
        "collect_s": collect_s,
        "update_s": update_s,
        "seconds_per_iteration": seconds,
        "seconds_per_agent_frame": seconds / frames,
        "physics_s": physics_s,
        "fused_update_s": fused_s,
        "floor_seconds_per_agent_frame": floor / frames,
    }


def fused_update_seconds(cfg: HTSEConfig, ppo, batch, repeats: int) -> float | None:
    """The fused torch reference of the same update (``ppo_speed.ReferencePPO``), where it fits the task: it
    is written for the point-mass tasks' 6 observation and 2 action entries (None elsewhere)."""
    if batch["observation"].shape[-1] != 6 or batch["action"].shape[-1] != 2:
        return None
    reference = reference_like(ppo, cfg)
    return best_of(lambda: reference.update(batch.clone()), repeats)


def embedding_row(windows: int, hidden: int, repeats: int) -> dict:
    """One gradient step of the embedding model on a batch of 128 from a dataset of ``windows`` windows."""
    torch.manual_seed(0)
    window, batch, obs_dim, act_dim = 50, 128, 6, 2
    dataset = TrajectoryDataset(window=window, capacity=windows, batch_size=batch)
    steps = windows * (window + 1)
    episodes = torch.randn(windows, window + 1, obs_dim).cumsum(1)
    rollout = {
        "observation": episodes,
        "position": episodes[..., :2],
        "action": torch.rand(windows, window + 1, act_dim) * 2 - 1,
    }
    td = TensorDict(rollout, batch_size=[windows, window + 1])
    td["next", "done"] = torch.zeros(windows, window + 1, 1, dtype=torch.bool)
    td["next", "done"][:, -1] = True
    dataset.extend(td)
    vae = TrajectoryVAE.from_dims(obs_dim, hidden_size=hidden)
    loss = TrajectoryEmbeddingLoss(vae, ZConditionedActor(obs_dim, act_dim))
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)

    def step() -> None:
        out = loss(dataset.sample())
        total = sum(out[k] for k in out.keys() if k.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    with torch_threads(HTSEConfig().training_threads()):
        seconds = best_of(step, repeats)
    return {"windows": len(dataset), "stored_steps": steps, "hidden_size": hidden, "step_s": seconds}


def plot(rows: list[dict], path: Path) -> None:
    """Seconds per agent-frame against N per task, with the floor (physics + fused update) dashed."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    tasks = sorted({row["task"] for row in rows}, key=[row["task"] for row in rows].index)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, task in enumerate(tasks):
        own = [row for row in rows if row["task"] == task]
        n = [row["num_agents"] for row in own]
        colour = f"C{i}"
        ax.plot(n, [1e6 * row["seconds_per_agent_frame"] for row in own], "o-", color=colour, label=task)
        ax.plot(n, [1e6 * row["floor_seconds_per_agent_frame"] for row in own], "--", color=colour, alpha=0.6)
    ax.set_xscale("log")
    ax.set_xticks(sorted({row["num_agents"] for row in rows}), labels=None)
    ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_xlabel("agents N (16 environments each)")
    ax.set_ylabel("microseconds per agent-frame")
    ax.set_ylim(bottom=0)
    ax.set_title("a PPO iteration, collect + update (dashed: physics + fused update)", fontsize=10)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["point", "maze", "intersection"])
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 20, 50, 100], help="population sizes N")
    parser.add_argument("--windows", type=int, nargs="+", default=[1_000, 5_000, 20_000])
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per figure (best of)")
    parser.add_argument("--output", type=Path, default=OUTPUT)
    parser.add_argument("--quick", action="store_true", help="smoke run: POINT, N = 2 and 4, one repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.tasks, args.agents, args.windows, args.repeats = ["point"], [2, 4], [300], 1
    torch.set_num_threads(1)
    rows = []
    print(
        f"{'task':>12} {'N':>4} | {'s/iter':>7} {'collect':>7} {'update':>7} | {'us/agent-frame':>14} {'floor':>6}"
    )
    for task in args.tasks:
        for n in args.agents:
            row = in_fresh_process(iteration_row, task, n, args.repeats)
            rows.append(row)
            print(
                f"{task:>12} {n:>4} | {row['seconds_per_iteration']:7.3f} {row['collect_s']:7.3f} "
                f"{row['update_s']:7.3f} | {1e6 * row['seconds_per_agent_frame']:14.2f} "
                f"{1e6 * row['floor_seconds_per_agent_frame']:6.2f}"
            )
    growth = {}
    for task in args.tasks:
        own = {row["num_agents"]: row["seconds_per_agent_frame"] for row in rows if row["task"] == task}
        small, large = min(own), max(own)
        growth[task] = own[large] / own[small]
        print(f"{task}: per agent-frame at N = {large} is {growth[task]:.2f}x N = {small} (goal: <= 1.3)")
    hidden = HTSEConfig().embedding_hidden
    embedding = [embedding_row(w, hidden, args.repeats) for w in args.windows]
    for row in embedding:
        print(f"embedding step, {row['windows']:>6} windows: {1e3 * row['step_s']:.0f} ms")
    plot(rows, FIGURE if args.output == OUTPUT else args.output.with_suffix(".png"))
    write_results(
        args.output,
        "population_scaling",
        rows,
        rows_key="rows",
        goal="seconds_per_agent_frame at N = 100 within 1.3x of N = 10",
        statistic=f"best of {args.repeats} after a warm-up",
        growth_largest_over_smallest=growth,
        embedding_step=embedding,
    )
    return {"rows": rows, "embedding_rows": embedding}


if __name__ == "__main__":
    main()
