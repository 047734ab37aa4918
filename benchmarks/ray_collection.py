"""Intersection collection in this process against 1, 2 and 4 Ray workers: frames per second and overhead per batch.

libsumo allows one simulation per process, so one process steps all of a population's intersections; with
``collector_workers = K`` (:class:`~torchrl_htse.collectors.PopulationCollector` with ``backend="ray"``)
each of K Ray actors steps ``E / K`` environments per agent in a simulation of its own, and the batches
come back in the same ``[N, E, T]`` layout. For the recipes' population (N = 10 agents, E = 16
environments each, 160 steps per batch, ``HTSEConfig.for_task("intersection")``), taking turns in every
round, this measures one batch of:

* ``in-process``: the collector of :func:`~torchrl_htse.experiment.make_population` (one SUMO here);
* ``ray K``: the same population collected by K Ray workers on a local cluster (``ray.init(num_cpus=K)``).

Per batch it also reports the weight push (``update_policy_weights_``) and the overhead: a Ray batch's time
minus the slowest worker's own collection time, estimated as in-process time / K (what K workers could
reach on K free cores). On a 2-core machine, 4 workers share 2 cores: the figure shows the overhead, not
a speed-up. Prints a table and writes ``benchmarks/results/ray_collection.json``.

Run: ``python benchmarks/ray_collection.py [--workers 1 2 4] [--repeats 3]`` (a few minutes on two cores).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import ray
import torch
from _results import write_results

from torchrl_htse.experiment import make_population
from torchrl_htse.htse import HTSEConfig

RESULTS = Path(__file__).parent / "results" / "ray_collection.json"


def time_batches(population, repeats: int) -> tuple[float, float]:
    """Best seconds per batch (after a warm-up batch) and best seconds per weight push."""
    batches = iter(population.collector)
    next(batches)
    best_batch = best_push = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        next(batches)
        best_batch = min(best_batch, time.perf_counter() - start)
        start = time.perf_counter()
        population.collector.update_policy_weights_()
        best_push = min(best_push, time.perf_counter() - start)
    return best_batch, best_push


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4], help="Ray worker counts K")
    parser.add_argument("--repeats", type=int, default=3, help="timed batches per figure (best of)")
    parser.add_argument("--agents", type=int, default=10)
    parser.add_argument("--envs", type=int, default=16)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    base = HTSEConfig.for_task("intersection", num_agents=args.agents, envs_per_agent=args.envs)
    frames = base.frames_per_iteration
    rows = []
    population = make_population(base)
    local, push = time_batches(population, args.repeats)
    population.collector.shutdown()
    rows.append({"collection": "in-process", "workers": 1, "batch_s": local, "frames_per_s": frames / local,
                 "weight_push_ms": 1e3 * push, "overhead_s": 0.0})  # fmt: skip
    for k in args.workers:
        ray.init(num_cpus=k, include_dashboard=False, log_to_driver=False)
        try:
            cfg = HTSEConfig.for_task(
                "intersection",
                num_agents=args.agents,
                envs_per_agent=args.envs,
                collector_workers=k,
                ray="local",
            )
            population = make_population(cfg)
            remote, push = time_batches(population, args.repeats)
            population.collector.shutdown()
        finally:
            ray.shutdown()
        rows.append({"collection": f"ray {k}", "workers": k, "batch_s": remote, "frames_per_s": frames / remote,
                     "weight_push_ms": 1e3 * push, "overhead_s": remote - local / k})  # fmt: skip
    for row in rows:
        print(
            f"{row['collection']:>10}: {row['frames_per_s']:8.0f} frames/s, {row['batch_s']:.3f} s a batch, "
            f"weights {row['weight_push_ms']:.1f} ms, overhead {row['overhead_s']:.3f} s"
        )
    write_results(
        RESULTS, "ray_collection", rows, frames_per_batch=frames, num_agents=args.agents,
        envs_per_agent=args.envs, cpus=torch.multiprocessing.cpu_count(), repeats=args.repeats,
    )  # fmt: skip
    return rows


if __name__ == "__main__":
    main()
