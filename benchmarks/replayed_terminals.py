"""How often a finished SAC run replays the ends of its episodes: on POINT and MAZE, reaching the goal.

For each finished run of the DPP replay study (``benchmarks/dpp_replay.py``; its layout
``<study>/<task>/<replay>/seed<k>/<run>/``), this loads the final replay buffer of ``checkpoints/last.pt`` and
reports the share of terminal transitions (``("next", "terminated")``) stored in it, and in the batches that
uniform sampling and DPP sampling draw from that same buffer (``--batches`` batches of the run's size). A DPP
run's batches come from its own sampler, with the TD errors it stored; for a uniform or prioritized run the DPP
column is the recipe's DPP sampler at ``--dpp-theta`` over the run's buffer, which holds no TD errors of its
own (every quality equal: diversity alone). The buffer holds the run's whole experience when the run's frames
fit its capacity, as in the study (400 iterations of 256 frames, 100,000 entries: all but the first 2,400).

It also reports how widely each sampler's batches spread over what the DPP is diverse on (the run's
``dpp_key``: POINT's and MAZE's next position, Pendulum's observation): the share of a grid over the buffer's
stored range of that entry (``floor(100 ** (1 / d))`` bins per dimension, 10 x 10 for a position) that one
batch falls in, mean over the batches, beside the share the whole buffer fills (the most a batch could reach).

Published runs hold no checkpoints, so this reads a study's working folder:

    python benchmarks/replayed_terminals.py runs/dpp_replay --tasks point maze

Prints a table and writes ``benchmarks/results/dpp_replay/replayed_terminals.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import torch
from _results import write_results
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from torchrl_htse.study import find_run

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "dpp_replay" / "replayed_terminals.json"
TERMINATED = ("next", "terminated")


def load_recipe():
    """``recipes/sac_dpp_replay.py`` as a module: its ``Config``, ``make_sampler`` and ``nested``."""
    spec = importlib.util.spec_from_file_location("sac_dpp_replay", ROOT / "recipes" / "sac_dpp_replay.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


class StateGrid:
    """A grid over the stored range of one entry: ``floor(100 ** (1 / d))`` bins for each of its ``d`` dimensions.

    Example:
        >>> grid = StateGrid(torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
        >>> grid.bins, grid.share(torch.tensor([[0.0, 0.0], [0.01, 0.02], [1.0, 1.0]]))
        (10, 0.02)
    """

    def __init__(self, stored: torch.Tensor) -> None:
        stored = stored.flatten(1).double()
        self.low, high = stored.min(0).values, stored.max(0).values
        self.width = (high - self.low).clamp_min(1e-12)
        self.bins = max(1, int(100 ** (1 / stored.shape[1]) + 1e-9))
        self.cells = self.bins ** stored.shape[1]

    def share(self, states: torch.Tensor) -> float:
        """The share of the grid's cells that ``states`` (``[B, ...]``) fall in."""
        index = (
            ((states.flatten(1).double() - self.low) / self.width * self.bins).long().clamp(0, self.bins - 1)
        )
        flat = (index * self.bins ** torch.arange(index.shape[1])).sum(1)
        return flat.unique().numel() / self.cells


def drawn_shares(
    buffer: TensorDictReplayBuffer, batches: int, seed: int, key: str | tuple[str, ...], grid: StateGrid
) -> tuple[float, float]:
    """Over ``batches`` batches drawn from ``buffer``: the mean share of terminal transitions in a batch and the
    mean share of ``grid``'s cells that a batch's ``key`` entries fall in."""
    torch.manual_seed(seed)
    terminal, covered = [], []
    for _ in range(batches):
        batch = buffer.sample()
        terminal.append(batch[TERMINATED].float().mean().item())
        covered.append(grid.share(batch[key]))
    return statistics.fmean(terminal), statistics.fmean(covered)


def run_row(recipe, run: Path, *, batches: int, dpp_theta: float) -> dict[str, Any]:
    """One run's shares: stored, drawn uniformly, drawn by DPP (see the module's docstring)."""
    saved = json.loads((run / "config.json").read_text())
    fields = recipe.Config.__dataclass_fields__
    cfg = recipe.Config(**{k: v for k, v in saved.items() if k in fields and k != "resume"})
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer_size),
        sampler=recipe.make_sampler(cfg),
        batch_size=cfg.batch_size,
    )
    buffer.load_state_dict(torch.load(run / "checkpoints" / "last.pt", weights_only=False)["replay"])
    if cfg.replay == "dpp":
        dpp = buffer.sampler
    else:
        dpp = recipe.make_sampler(dataclasses.replace(cfg, replay="dpp", dpp_theta=dpp_theta))
    storage, size = buffer.storage, len(buffer)
    commit = json.loads((run / "summary.json").read_text()).get("commit", "unknown")
    row = {"replay": cfg.replay, "seed": cfg.seed, "commit": commit, "entries": size}
    stored = storage[:size]
    key = recipe.nested(cfg.dpp_key)
    grid = StateGrid(stored[key])
    row["stored"] = stored[TERMINATED].float().mean().item()
    row |= {"state_key": cfg.dpp_key, "grid_cells": grid.cells, "coverage_stored": grid.share(stored[key])}
    for name, sampler in (("uniform", RandomSampler()), ("dpp", dpp)):
        drawn = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=cfg.batch_size)
        row[f"drawn_{name}"], row[f"coverage_{name}"] = drawn_shares(drawn, batches, cfg.seed, key, grid)
    row["dpp_over_uniform"] = row["drawn_dpp"] / row["drawn_uniform"] if row["drawn_uniform"] else None
    return row


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| task | replay | seed | terminal: stored | drawn uniformly | drawn by DPP | DPP / uniform "
        "| grid cells: stored | a uniform batch | a DPP batch |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "-" if r["dpp_over_uniform"] is None else f"{r['dpp_over_uniform']:.1f}"
        lines.append(
            f"| {r['task']} | {r['replay']} | {r['seed']} | {100 * r['stored']:.3f}% | "
            f"{100 * r['drawn_uniform']:.3f}% | {100 * r['drawn_dpp']:.3f}% | {ratio} | "
            f"{r['coverage_stored']:.2f} | {r['coverage_uniform']:.2f} | {r['coverage_dpp']:.2f} |"
        )
    lines.append(
        "\nTerminal: the share of terminal transitions (POINT and MAZE: the goal). Grid cells: the share of a grid "
        "over the buffer's stored range of the DPP's entry (`state_key`) that the whole buffer, and one batch "
        "(mean over the batches), falls in."
    )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="a DPP replay study's folder, with the runs' checkpoints")
    parser.add_argument(
        "--tasks", nargs="+", default=["point", "maze"], help="task folders (default: point maze)"
    )
    parser.add_argument("--batches", type=int, default=400, help="batches drawn per sampler (default: 400)")
    parser.add_argument(
        "--dpp-theta", type=float, default=0.8, help="theta of the DPP column for non-DPP runs (default: 0.8)"
    )
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.batches < 1:
        parser.error(f"--batches must be >= 1, got {args.batches}")
    torch.set_num_threads(1)
    recipe = load_recipe()
    rows = []
    for task in args.tasks:
        for folder in sorted((args.study / task).glob("*/seed*")):
            run = find_run(folder)
            if (
                run is None
                or not (run / "summary.json").exists()
                or not (run / "checkpoints" / "last.pt").exists()
            ):
                continue
            rows.append(
                {"task": task, **run_row(recipe, run, batches=args.batches, dpp_theta=args.dpp_theta)}
            )
            print(f"{task} {rows[-1]['replay']} seed {rows[-1]['seed']}: done", flush=True)
    if not rows:
        raise SystemExit(f"error: no finished run with a checkpoint under {args.study} for {args.tasks}")
    table = markdown(rows)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text(table)
    write_results(
        args.out, "replayed_terminals", rows, commit=", ".join(sorted({r["commit"] for r in rows})),
        batches=args.batches, dpp_theta_for_other_replays=args.dpp_theta,
    )  # fmt: skip


if __name__ == "__main__":
    main()
