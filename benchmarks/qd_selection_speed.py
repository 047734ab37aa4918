"""How long QD-PPO's Pareto selection takes as its pool grows, against the first version, and its share of an iteration.

``ParetoSelection.select`` at the default POINT settings (10 agents, 16 environments each), on a pool
and an outcome archive filled as a run fills them by iteration ``t``: ``min(10 t, pool_capacity)`` agents
(``pool_capacity`` None: every agent seen, 10 to 7,000; the default 500: iterations 100 to 700) and 80
outcomes per iteration (POINT's 200-step episodes end every other iteration of 100 steps, in 160
environments). Each call is one iteration's: 80 new outcomes join the archive (untimed, the novelty
reward's work), then the timed ``select`` adds the 10 evaluated agents and selects. Two variants take
turns on identical pools, archives and evaluations:

* fast: :class:`~torchrl_htse.baselines.qd.ParetoSelection` (novelty kept up to date against the
  outcomes added since the last call, fronts in ``O(M log M)``, crowding for all fronts at once, the
  agents stored one row per agent of a tensor per parameter and swapped in with one copy);
* reference: ``_reference.ReferenceParetoSelection``, the first version (every agent against the
  whole archive at every call, twice per selection; an ``[M, M]`` dominance matrix; crowding front by
  front; one tensordict per stored agent, each swapped-in agent copied on its own).

``same_picks`` says that both selected the same agents in the same order at every call. Each time's
share of an iteration puts it beside the rest of a default iteration, each part the best of
``--repeats`` in the same process: one batch collected (10 x 16 x 100 frames), one PPO update (with
the policy weights pushed to the collector) and one evaluation of the population, which QD-PPO makes
before every selection (leaving out the novelty reward and logging, so the shares are upper bounds).

Two short real runs of ``recipes/qd_ppo.py`` (default settings, ``--train-threads 1``), one per
variant, give an iteration's wall time and the parts of the recipe's ``selection`` block: the
evaluation before the selection, ``select`` and the report's ``record_selection`` (which rewrites
``selections.json`` with every event so far). The last table is that file's write at 30, 350 and 700
events, with each event's ``dataclasses.asdict`` (the first version) and its ``to_dict``. One torch
thread throughout. Prints tables and writes ``benchmarks/results/qd_selection_speed.json``.

Run: ``python benchmarks/qd_selection_speed.py [--repeats 3] [--run-iterations 30]`` (about 3 minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import torch
from _results import write_results
from _timing import interleaved_best_seconds
from tensordict import TensorDict

from torchrl_htse.baselines.qd import ParetoSelection, ParetoSelectionEvent, QDConfig, make_qd_population
from torchrl_htse.baselines.qd._reference import ReferenceParetoSelection
from torchrl_htse.experiment import PopulationReport, RecipeRun, evaluate_population

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "qd_selection_speed.json"
OUTCOMES_PER_ITERATION = 80  # 160 POINT episodes of 200 steps end every other iteration of 100 steps
#: (pool_capacity, iteration t) of the measured states: every agent seen, then the default capacity
STATES = ((None, 1), (None, 10), (None, 100), (None, 700), (500, 100), (500, 350), (500, 700))


def fake_evaluation(generator: torch.Generator, num_agents: int) -> SimpleNamespace:
    """What ``select`` reads of an evaluation: returns, and a rollout ``[N, 1, 2]`` ending at the outcomes."""
    outcomes = random_outcomes(generator, num_agents)
    position = outcomes.view(num_agents, 1, 1, 2).expand(num_agents, 1, 2, 2).clone()
    mask = torch.ones(num_agents, 1, 2, dtype=torch.bool)
    rollout = TensorDict({"next": {"position": position}, "collector": {"mask": mask}}, [num_agents, 1, 2])
    return SimpleNamespace(returns=returns_of(outcomes), rollout=rollout)


def random_outcomes(generator: torch.Generator, n: int) -> torch.Tensor:
    """Final positions spread over POINT's arena."""
    return torch.rand(n, 2, generator=generator) * 4.0 - 2.0


def returns_of(outcomes: torch.Tensor) -> torch.Tensor:
    """A return that falls with the distance to a goal, as POINT's does."""
    return -100.0 * (outcomes - torch.tensor([1.5, 1.5])).norm(dim=1)


def make_selections(cfg: QDConfig, population, pool_size: int, archive_size: int, seed: int) -> dict:
    """The two variants' selections, on identical pools of ``pool_size`` agents and archives, as after a selection."""
    selections = {
        "fast": ParetoSelection(cfg, population),
        "reference": ReferenceParetoSelection(cfg, population),
    }
    g = torch.Generator().manual_seed(seed)
    archive = random_outcomes(g, archive_size)
    params = population.ppo.actor_population.params.data
    batches = [random_outcomes(g, cfg.num_agents) for _ in range(pool_size // cfg.num_agents)]
    for selection in selections.values():
        selection.archive.add(archive)
        for outcomes in batches:
            selection.pool.add(params, returns_of(outcomes), outcomes)
    if batches:  # the novelty the last selection remembered
        selections["fast"].pool.objectives(selections["fast"].archive)
    return selections


def time_selections(population, pool_capacity: int | None, iteration: int, repeats: int) -> dict:
    """One row: seconds per ``select`` of each variant at iteration ``iteration``'s state, taking turns."""
    cfg = QDConfig(pool_capacity=pool_capacity)
    seen = cfg.num_agents * (iteration - 1)  # the agents of the iterations before
    kept = seen if pool_capacity is None else min(seen, pool_capacity)
    selections = make_selections(
        cfg, population, kept, OUTCOMES_PER_ITERATION * (iteration - 1), seed=iteration
    )
    g = torch.Generator().manual_seed(10_000 + iteration)
    times: dict[str, list[float]] = {name: [] for name in selections}
    same = True
    for call in range(repeats + 1):  # the first call warms up
        new_outcomes, evaluation = (
            random_outcomes(g, OUTCOMES_PER_ITERATION),
            fake_evaluation(g, cfg.num_agents),
        )
        picks = {}
        for name, selection in selections.items():
            selection.archive.add(new_outcomes)
            start = time.perf_counter()
            picks[name] = selection.select(iteration + call, evaluation).selected
            if call:
                times[name].append(time.perf_counter() - start)
        same = same and picks["fast"] == picks["reference"]
    fast, reference = min(times["fast"]), min(times["reference"])
    return {
        "pool_capacity": pool_capacity,
        "iteration": iteration,
        "pool_size": kept + cfg.num_agents,  # the agents ranked by the (first timed) selection
        "archive_size": OUTCOMES_PER_ITERATION * iteration,
        "reference_ms": 1e3 * reference,
        "fast_ms": 1e3 * fast,
        "speedup": reference / fast,
        "same_picks": same,
    }


@contextlib.contextmanager
def patched(owner: object, name: str, wrapper: Callable) -> Iterator[None]:
    """``owner.name`` replaced by ``wrapper(original)`` inside the block."""
    original = getattr(owner, name)
    setattr(owner, name, wrapper(original))
    try:
        yield
    finally:
        setattr(owner, name, original)


def timer(seconds: list[float]) -> Callable:
    """A wrapper that appends each call's wall time to ``seconds``."""

    def wrap(fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds.append(time.perf_counter() - start)

        return timed

    return wrap


def iteration_clock(ends: list[float]) -> Callable:
    """A wrapper of ``RecipeRun.iterations`` that notes the time each iteration's batch arrives."""

    def wrap(fn: Callable) -> Callable:
        def iterations(*args, **kwargs):
            for item in fn(*args, **kwargs):
                ends.append(time.perf_counter())
                yield item
            ends.append(time.perf_counter())

        return iterations

    return wrap


def real_run(iterations: int, variant: str) -> dict:
    """A short default POINT run of ``recipes/qd_ppo.py``: per iteration, its wall time and the selection's parts."""
    sys.path.insert(0, str(ROOT / "recipes"))
    import qd_ppo

    seconds = {"select": [], "snapshot": [], "record_selection": []}
    ends: list[float] = []
    kind = {"fast": ParetoSelection, "reference": ReferenceParetoSelection}[variant]
    with (
        tempfile.TemporaryDirectory() as runs,
        patched(qd_ppo, "ParetoSelection", lambda _: kind),
        patched(kind, "select", timer(seconds["select"])),
        patched(PopulationReport, "snapshot", timer(seconds["snapshot"])),
        patched(PopulationReport, "record_selection", timer(seconds["record_selection"])),
        patched(RecipeRun, "iterations", iteration_clock(ends)),
    ):
        cfg = qd_ppo.Config(iterations=iterations, runs=runs, progress=False, train_threads=1)
        qd_ppo.main(cfg)
    torch.set_num_threads(1)  # TorchRL resets it when a collector stops
    walls = [b - a for a, b in itertools.pairwise(ends[1:])]  # iterations 2..: the first warms up
    selects = seconds["select"][1:]
    return {
        "variant": variant,
        "iterations": iterations,
        "iteration_ms": 1e3 * statistics.mean(walls),
        "select_ms": 1e3 * statistics.mean(selects),
        "evaluation_before_ms": 1e3 * statistics.mean(seconds["snapshot"][1:]),
        "record_selection_ms": 1e3 * statistics.mean(seconds["record_selection"][1:]),
        "rest_ms": 1e3 * (statistics.mean(walls) - statistics.mean(selects)),
        "select_share": statistics.mean(selects) / statistics.mean(walls),
    }


def iteration_parts(population, cfg: QDConfig, repeats: int) -> dict:
    """The rest of a default iteration, part by part, in ms: one batch collected, one PPO update, one evaluation."""
    torch.set_num_threads(1)
    batches, last = iter(population.collector), {}

    def collect() -> None:
        last["batch"] = next(batches)

    def update() -> None:
        population.ppo.update(last["batch"])
        population.collector.update_policy_weights_()

    collect()
    best = interleaved_best_seconds(
        {
            "collect": collect,
            "update": update,
            "evaluate": lambda: evaluate_population(population.collector, cfg.task, seed=cfg.seed + 1),
        },
        repeats,
    )
    return {f"{name}_ms": 1e3 * seconds for name, seconds in best.items()}


def synthetic_event(iteration: int) -> ParetoSelectionEvent:
    """A selection of 10 agents from a pool of 510, 8 of them swapped in: what ``selections.json`` holds per iteration."""
    g = torch.Generator().manual_seed(iteration)
    ids = torch.randint(0, 10 * iteration + 10, (10,), generator=g).tolist()
    return ParetoSelectionEvent(
        iteration=iteration,
        selected=ids,
        kept=[0, 1],
        mutated=list(range(2, 10)),
        replacements=[(slot, ids[slot]) for slot in range(2, 10)],
        returns=(-200 * torch.rand(10, generator=g)).tolist(),
        novelty=torch.rand(10, generator=g).tolist(),
        pool_size=510,
        quality=[0, 1, 2, 3, 4],
        diversity=[5, 6, 7, 8, 9],
    )


def selections_json(counts: tuple[int, ...], repeats: int) -> list[dict]:
    """ms to write ``selections.json`` with ``n`` events, as the report does after every selection, per ``to_dict``."""
    rows = []
    with tempfile.TemporaryDirectory() as runs:
        run = RecipeRun(QDConfig(runs=runs, progress=False), "qd_ppo")
        for n in counts:
            events = [synthetic_event(i) for i in range(1, n + 1)]
            best = interleaved_best_seconds(
                {
                    "asdict": lambda events=events: run.write_json(
                        "selections.json", [asdict(e) for e in events]
                    ),
                    "to_dict": lambda events=events: run.write_json(
                        "selections.json", [e.to_dict() for e in events]
                    ),
                },
                repeats,
            )
            rows.append({"events": n, "asdict_ms": 1e3 * best["asdict"], "to_dict_ms": 1e3 * best["to_dict"]})
        run.close()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per measurement (best kept)")
    parser.add_argument("--run-iterations", type=int, default=30, help="iterations of each real run")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    runs = [real_run(args.run_iterations, variant) for variant in ("fast", "reference")]
    print(
        f"{'variant':>9} {'iteration':>10} {'select':>8} {'eval before':>11} {'record':>7} {'share':>6}  (ms)"
    )
    for r in runs:
        print(
            f"{r['variant']:>9} {r['iteration_ms']:>10.1f} {r['select_ms']:>8.2f} {r['evaluation_before_ms']:>11.1f} "
            f"{r['record_selection_ms']:>7.2f} {r['select_share']:>6.1%}"
        )

    cfg = QDConfig()
    population = make_qd_population(cfg)
    parts = iteration_parts(population, cfg, args.repeats)
    rest_ms = sum(parts.values())
    print("rest of an iteration (best of each part):", {k: round(v, 1) for k, v in parts.items()})
    rows = []
    print(f"{'capacity':>8} {'t':>4} {'pool':>5} {'archive':>7} {'reference ms':>12} {'fast ms':>8} "
          f"{'speed-up':>8} {'ref share':>9} {'fast share':>10} same")  # fmt: skip
    for pool_capacity, iteration in STATES:
        torch.set_num_threads(1)
        row = time_selections(population, pool_capacity, iteration, args.repeats)
        row["reference_share"] = row["reference_ms"] / (rest_ms + row["reference_ms"])
        row["fast_share"] = row["fast_ms"] / (rest_ms + row["fast_ms"])
        rows.append(row)
        print(
            f"{pool_capacity!s:>8} {iteration:>4} {row['pool_size']:>5} {row['archive_size']:>7} "
            f"{row['reference_ms']:>12.1f} {row['fast_ms']:>8.2f} {row['speedup']:>7.1f}x "
            f"{row['reference_share']:>9.1%} {row['fast_share']:>10.1%} {row['same_picks']}"
        )
    population.collector.shutdown()
    writes = selections_json((30, 350, 700), args.repeats)
    for w in writes:
        print(
            f"selections.json, {w['events']:>3} events: {w['asdict_ms']:.1f} ms (asdict), {w['to_dict_ms']:.1f} ms"
        )
    write_results(
        RESULTS, "qd_selection_speed", {"selection": rows, "real_runs": runs, "selections_json": writes},
        repeats=args.repeats, outcomes_per_iteration=OUTCOMES_PER_ITERATION, **parts,
    )  # fmt: skip


if __name__ == "__main__":
    main()
