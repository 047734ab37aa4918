"""Speed of the trajectory embedding model: trajectories per second for a fit step and for ``embed``.

At batch 128 and T = 50 (51 states of POINT's 6 features, 2-D actions), for each ``--hidden`` size:

* fit: one step of :class:`~torchrl_htse.objectives.TrajectoryEmbeddingLoss` (encoder, sampled z,
  autoregressive decoder rollout, contrastive term, BC) + backward + Adam;
* fit with teacher forcing (the decoder fed the true states);
* embed: :meth:`~torchrl_htse.modules.TrajectoryVAE.embed` under ``torch.no_grad()``.

Prints a table and writes ``benchmarks/results/embedding_speed.json``. Each figure is the median of
``--repeats`` timings after one warm-up. Run: ``python benchmarks/embedding_speed.py``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from _results import write_results
from tensordict import TensorDict

from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss

RESULTS = Path(__file__).parent / "results" / "embedding_speed.json"


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(hidden: int, batch: int, steps: int, repeats: int) -> dict[str, float]:
    torch.manual_seed(0)
    td = TensorDict(
        observation=torch.randn(batch, steps + 1, 6),
        position=torch.randn(batch, steps + 1, 2),
        action=torch.rand(batch, steps + 1, 2) * 2 - 1,
        batch_size=[batch, steps + 1],
    )
    vae = TrajectoryVAE.from_dims(6, hidden_size=hidden)
    loss = TrajectoryEmbeddingLoss(vae, ZConditionedActor(6, 2))
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)

    def fit_step() -> None:
        out = loss(td)
        total = out["loss_reconstruction"] + out["loss_kl"] + out["loss_contrastive"] + out["loss_bc"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    def embed() -> None:
        with torch.no_grad():
            vae.embed(td)

    fit = median_seconds(fit_step, repeats)
    vae.decoder.teacher_forcing = 1.0
    fit_forced = median_seconds(fit_step, repeats)
    embedding = median_seconds(embed, repeats)
    return {
        "hidden_size": hidden,
        "fit_step_s": fit,
        "fit_trajectories_per_s": batch / fit,
        "fit_teacher_forcing_step_s": fit_forced,
        "fit_teacher_forcing_trajectories_per_s": batch / fit_forced,
        "embed_s": embedding,
        "embed_trajectories_per_s": batch / embedding,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 128], help="LSTM hidden sizes")
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--steps", type=int, default=50, help="T: the window has T + 1 states")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rows = [measure(hidden, args.batch, args.steps, args.repeats) for hidden in args.hidden]
    print(f"batch {args.batch} x {args.steps + 1} states x 6 features, {torch.get_num_threads()} thread(s)")
    print(
        f"{'hidden':>6} {'fit traj/s':>11} {'fit (TF) traj/s':>16} {'embed traj/s':>13} {'fit step ms':>12}"
    )
    for row in rows:
        print(
            f"{row['hidden_size']:>6} {row['fit_trajectories_per_s']:>11.0f} "
            f"{row['fit_teacher_forcing_trajectories_per_s']:>16.0f} {row['embed_trajectories_per_s']:>13.0f} "
            f"{1e3 * row['fit_step_s']:>12.0f}"
        )
    write_results(
        args.out,
        "embedding_speed",
        rows,
        batch=args.batch,
        steps=args.steps,
        repeats=args.repeats,
    )


if __name__ == "__main__":
    main()
