"""How long one deterministic evaluation of the population takes, with and without the plain-tensor action.

Every recipe evaluates its N agents (one episode each, their mean actions) every ``eval_interval``
iterations, HTSE before each selection and QD-PPO after every iteration. Per task (POINT, 200 steps;
MAZE, 400) and N in {10, 20}, taking turns in every round:

* fast: ``PopulationCollector.evaluate`` as the recipes run it, ``ReplayScoredActor`` writing
  ``TanhNormal``'s deterministic action and its log-probability on plain tensors;
* distribution: the same, with the actor building the ``TanhNormal`` (twice per step: once for the
  action, once to re-score it), as before that path existed.

Both write the same actions and log-probabilities to the bit (``tests/modules/test_tanh_normal.py``).
Each figure is the best of ``--repeats`` timings after a warm-up. Prints a table and writes
``benchmarks/results/evaluation_speed.json``. Run: ``python benchmarks/evaluation_speed.py`` (about a minute).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from _results import write_results
from _timing import interleaved_best_seconds

from torchrl_htse.experiment import make_population
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.modules import ReplayScoredActor

RESULTS = Path(__file__).parent / "results" / "evaluation_speed.json"


def measure(task: str, num_agents: int, repeats: int) -> dict:
    """One row: seconds per evaluation of ``num_agents`` agents on ``task``, fast and through the distribution."""
    torch.manual_seed(0)
    cfg = HTSEConfig.for_task(task, num_agents=num_agents, envs_per_agent=2)
    collector = make_population(cfg).collector
    actors = [m for m in collector.policy.modules() if isinstance(m, ReplayScoredActor)]
    if not actors or any(a._tanh_normal is None for a in actors):
        raise RuntimeError("the recipes' actor has no plain-tensor path to compare")
    math = actors[0]._tanh_normal

    def evaluate(fast: bool):
        for actor in actors:
            actor._tanh_normal = math if fast else None
        return collector.evaluate(seed=1)

    torch.set_num_threads(1)
    same = torch.equal(evaluate(True)["action"], evaluate(False)["action"])
    best = interleaved_best_seconds(
        {"fast": lambda: evaluate(True), "distribution": lambda: evaluate(False)}, repeats
    )
    steps = cfg.task.max_steps
    collector.shutdown()
    torch.set_num_threads(1)  # TorchRL resets it when a collector stops
    return {
        "task": task,
        "num_agents": num_agents,
        "steps": steps,
        "fast_s": best["fast"],
        "distribution_s": best["distribution"],
        "fast_ms_per_step": 1e3 * best["fast"] / steps,
        "speedup": best["distribution"] / best["fast"],
        "same_actions": same,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 20])
    parser.add_argument("--tasks", nargs="+", default=["point", "maze"])
    args = parser.parse_args(argv)
    rows = [measure(task, n, args.repeats) for task in args.tasks for n in args.agents]
    print(f"{'task':>6} {'N':>3} {'steps':>5} {'fast (s)':>9} {'dist. (s)':>9} {'speed-up':>8} same")
    for r in rows:
        print(
            f"{r['task']:>6} {r['num_agents']:>3} {r['steps']:>5} {r['fast_s']:>9.3f} {r['distribution_s']:>9.3f} "
            f"{r['speedup']:>7.2f}x {r['same_actions']}"
        )
    write_results(RESULTS, "evaluation_speed", rows, repeats=args.repeats)


if __name__ == "__main__":
    main()
