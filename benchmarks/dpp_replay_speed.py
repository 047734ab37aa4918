"""Cost of a DPP replay batch (``DPPSampler``) against uniform and prioritized sampling and a SAC update.

One ``rb.sample(256)`` from a ``TensorDictReplayBuffer`` of 100k POINT-sized transitions (observation 6,
position 2, action 2) with TorchRL's ``RandomSampler``, proportional PER (``TensorPrioritizedSampler``:
TorchRL's ``PrioritizedSampler`` on plain tensors, since its C++ trees do not load against torch 2.13) and
``DPPSampler`` with pools of 2x and 4x the batch, over ``next.position`` (2-d) and ``observation`` (6-d),
quality the stored TD errors; and one SAC update at batch 256 (TorchRL ``SACLoss`` on the networks of
``recipes/sac_dpp_replay.py``: two hidden layers of 256, two Q-networks, the loss, its backward, Adam and
``SoftUpdate``, the batch already sampled). Goal (issue 34): a DPP sample costs at most 1.5x the SAC update.

Each time is the best of ``--repeats`` rounds, the variants taking turns in every round (``_timing.py``),
on one torch thread and one BLAS thread. Prints the table and writes
``benchmarks/results/dpp_replay_speed.json`` and its page ``docs/generated/dpp_replay_speed.md``.

Run: ``python benchmarks/dpp_replay_speed.py [--repeats 30] [--batch-size 256] [--capacity 100000]``
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before NumPy starts its BLAS threads: they spin against other load

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402

import torch  # noqa: E402
from _results import measured_commit, write_results  # noqa: E402
from _timing import interleaved_best_seconds  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import Bounded, LazyTensorStorage, RandomSampler, TensorDictReplayBuffer  # noqa: E402
from torchrl.objectives import SACLoss, SoftUpdate  # noqa: E402

from torchrl_htse.dpp import DPPSampler, TensorPrioritizedSampler  # noqa: E402

#: the recipe whose SAC update the DPP batches are measured against
_recipe = importlib.util.spec_from_file_location(
    "sac_dpp_replay", pathlib.Path(__file__).resolve().parents[1] / "recipes" / "sac_dpp_replay.py"
)
SAC_RECIPE = importlib.util.module_from_spec(_recipe)
sys.modules["sac_dpp_replay"] = SAC_RECIPE  # its dataclasses look their module up
_recipe.loader.exec_module(SAC_RECIPE)

REPO = pathlib.Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "dpp_replay_speed.json"
OBSERVATION, ACTION, POSITION = 6, 2, 2  # POINT's sizes
GOAL_RATIO = 1.5  # a DPP sample at most this many SAC updates
#: the code this benchmark measures: the commit is marked dirty only for uncommitted changes to it
MEASURED = ("torchrl_htse/dpp", "benchmarks/dpp_replay_speed.py")


def transitions(n: int, seed: int) -> TensorDict:
    """``n`` random transitions of POINT's sizes, with TD errors as a loss writes them."""
    g = torch.Generator().manual_seed(seed)
    observation = torch.randn(n, OBSERVATION, generator=g)
    return TensorDict(
        {
            "observation": observation,
            "action": torch.rand(n, ACTION, generator=g) * 2 - 1,
            "td_error": torch.rand(n, generator=g),
            ("next", "observation"): observation + 0.1 * torch.randn(n, OBSERVATION, generator=g),
            ("next", "position"): observation[:, :POSITION],
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )


def sac_update(hidden: int) -> tuple[SACLoss, SoftUpdate, torch.optim.Optimizer]:
    """The recipe's own SAC (``recipes/sac_dpp_replay.py``: its networks, loss, targets and Adam)."""
    spec = Bounded(-1.0, 1.0, shape=(ACTION,))
    example = TensorDict({"observation": torch.zeros(2, OBSERVATION)}, batch_size=[2])
    actor, qvalue = SAC_RECIPE.make_sac(spec, hidden, example)
    return SAC_RECIPE.make_sac_loss(actor, qvalue, gamma=0.99, tau=0.005, lr=3e-4)


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    data = transitions(args.capacity, args.seed)
    samplers = {
        ("uniform", "-", 1): RandomSampler(),
        ("prioritized", "-", 1): TensorPrioritizedSampler(args.capacity, alpha=0.6, beta=0.4),
    }
    for key, name in ((("next", "position"), "next.position"), ("observation", "observation")):
        for pool in (2, 4):
            samplers["dpp", name, pool] = DPPSampler(args.capacity, key, pool_factor=pool)
    buffers = {}
    for name, sampler in samplers.items():
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(args.capacity), sampler=sampler)
        # extend stores "td_error" as the priority: PER's, and the DPP's quality
        rb.extend(data.clone(), update_priority=name[0] != "uniform")
        buffers[name] = rb

    loss, target, optimizer = sac_update(args.hidden)
    batch = buffers["uniform", "-", 1].sample(args.batch_size)

    def update() -> None:
        losses = loss(batch.clone())
        optimizer.zero_grad()
        (losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]).backward()
        optimizer.step()
        target.step()

    fns = {"sac_update": update}
    fns |= {name: (lambda rb=rb: rb.sample(args.batch_size)) for name, rb in buffers.items()}
    best = interleaved_best_seconds(fns, args.repeats)
    sac = best.pop("sac_update")
    rows = [
        {
            "sampler": kind,
            "embedding": embedding,
            "pool": pool * args.batch_size if kind == "dpp" else "-",
            "sample_ms": round(seconds * 1e3, 3),
            "x_uniform": round(seconds / best["uniform", "-", 1], 2),
            "x_sac_update": round(seconds / sac, 3),
        }
        for (kind, embedding, pool), seconds in best.items()
    ]
    goals = [
        {
            "goal": f"DPP sample <= {GOAL_RATIO}x a SAC update, {row['embedding']} pool {row['pool']}",
            "value": row["x_sac_update"],
            "met": row["x_sac_update"] <= GOAL_RATIO,
        }
        for row in rows
        if row["sampler"] == "dpp"
    ]
    return {
        "batch_size": args.batch_size,
        "capacity": args.capacity,
        "hidden": args.hidden,
        "sac_update_ms": round(sac * 1e3, 3),
        "timing": f"best of {args.repeats} rounds after a warm-up, the variants taking turns in each round",
        "goals": goals,
        "rows": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args()
    commit = measured_commit(MEASURED)  # before the run: what was measured, whatever changes during it
    result = run(args)
    print(f"one SAC update at batch {args.batch_size}: {result['sac_update_ms']:.2f} ms")
    print(
        f"{'sampler':>12} {'embedding':>14} {'pool':>5} {'sample (ms)':>12} {'x uniform':>10} {'x SAC update':>13}"
    )
    for row in result["rows"]:
        print(
            f"{row['sampler']:>12} {row['embedding']:>14} {row['pool']!s:>5} {row['sample_ms']:>12.3f} "
            f"{row['x_uniform']:>10.1f} {row['x_sac_update']:>13.2f}"
        )
    for goal in result["goals"]:
        print(f"{goal['goal']}: {goal['value']:.2f} ({'met' if goal['met'] else 'NOT met'})")
    rows = result.pop("rows")
    write_results(args.out, "dpp_replay_speed", rows, commit=commit, **result)


if __name__ == "__main__":
    main()
