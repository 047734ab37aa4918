"""How often an agent's *sampled* rollouts still follow its deterministic route, with and without a noise ceiling.

PPO trains on sampled actions. An agent whose deterministic policy reaches the goal but whose sampled
rollouts do not gives PPO no episode that shows the route, and training can lose it. For every agent at
the goal in a run's evaluation, this rolls the policy out from ``--starts`` random starts, once with
the mean action and once sampling, and again sampling with its pre-tanh scale ``s`` put under each
ceiling ``c`` as ``--max-action-scale c`` does (``c * tanh(s / c)``), and writes the success rates.

    python benchmarks/action_noise.py benchmarks/results/htse_maze_experiments/elitist_seed0/htse_maze-<time> \
        --iteration 750
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, ROOT, write_results

from torchrl_htse.modules import LOC_BOUND, capped_scale
from torchrl_htse.zoo import export_run, load_population

CEILINGS = (0.3, 1.0, 1.5, 3.0, None)


class _CeiledSampler(TensorDictModuleBase):
    """An agent's actor that samples its TanhNormal with the scale under a ceiling (``None``: as it is)."""

    def __init__(
        self, actor: TensorDictModuleBase, ceiling: float | None, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.actor, self.ceiling, self.generator = actor, ceiling, generator
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

    def forward(self, tensordict):
        tensordict = self.actor(tensordict)
        loc, scale = tensordict["loc"], tensordict["scale"]
        if self.ceiling is not None:
            scale = capped_scale(scale, self.ceiling)
        location = LOC_BOUND * torch.tanh(loc / LOC_BOUND)  # tanh_loc, as the recipes' TanhNormal
        noise = torch.randn(loc.shape, generator=self.generator)
        tensordict["action"] = (location + noise * scale).tanh()
        return tensordict


def success_rate(task, policy, starts: int, seed: int, mode: ExplorationType) -> float:
    """Fraction of ``starts`` episodes (random starts, seeded) in which ``policy`` reaches the goal."""
    env = task.build((1, starts))
    env.set_seed(seed)
    with set_exploration_type(mode), torch.no_grad():
        rollout = env.rollout(task.max_steps, policy, break_when_any_done=False)
    rollout.set(("collector", "mask"), torch.ones(rollout.batch_size, dtype=torch.bool))
    return float(task.success(rollout).float().mean())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="a run directory with checkpoints")
    parser.add_argument("--iteration", type=int, default=None, help="a kept evaluation (default: the last)")
    parser.add_argument("--starts", type=int, default=64, help="episodes per measurement")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--out", type=Path, default=None, help="default: results/action_noise_<task>.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    zoo = load_population(export_run(args.run, Path(tempfile.mkdtemp()) / "zoo.pt", iteration=args.iteration))
    task = zoo.task
    if task.success is None:
        raise SystemExit(f"run: its task {task.name!r} has no success test")
    rows = []
    for agent in zoo.agents:
        if not agent.success:
            continue
        generator = torch.Generator().manual_seed(args.seed)
        reset = task.build((1, 1))
        reset.set_seed(args.seed)
        scale = agent.actor(reset.reset().squeeze(0))["scale"].reshape(-1).tolist()
        row = {
            "agent": agent.index,
            "route": agent.route,
            "return": agent.return_,
            "scale_at_start": scale,
            "deterministic": success_rate(
                task, agent.actor, args.starts, args.seed, ExplorationType.DETERMINISTIC
            ),
        }
        for ceiling in CEILINGS:
            sampler = _CeiledSampler(agent.actor, ceiling, generator)
            rate = success_rate(task, sampler, args.starts, args.seed, ExplorationType.DETERMINISTIC)
            row[f"sampled_ceiling_{ceiling}" if ceiling is not None else "sampled"] = rate
        rows.append(row)
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()})
    if not rows:
        raise SystemExit("run: no agent is at the goal in that evaluation")
    out = args.out or RESULTS / f"action_noise_{task.name}.json"
    run = args.run.resolve()
    shown = str(run.relative_to(ROOT)) if run.is_relative_to(ROOT) else run.name  # no machine paths
    write_results(
        out,
        "action_noise",
        rows,
        run=shown,
        iteration=zoo.iteration,
        starts=args.starts,
        seed=args.seed,
    )


if __name__ == "__main__":
    main()
