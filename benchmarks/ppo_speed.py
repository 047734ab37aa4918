"""PopulationPPO.update against a fused pure-torch reference of the same update, at the recipes' shapes.

The population is the one :func:`~torchrl_htse.experiment.make_population` builds for HTSE on POINT
(``HTSEConfig.for_task("point")``: E = 16 environments per agent, T = 100 steps per iteration, 4
epochs of minibatches of 128 samples per agent, lr 3e-4, gamma 0.99, GAE lambda 1), with the
baselines' fresh agents (:func:`~torchrl_htse.experiment.make_policy_nets`: TanhNormal MLP (64, 64)
actors, MLP (64, 64) critics), for N in {10, 20, 50}. One batch is collected on POINT; then, taking
turns, each of the two updates runs on a copy of it:

* ours: :meth:`~torchrl_htse.population.PopulationPPO.update` (GAE, the minibatch epochs and the
  per-agent statistics it returns);
* the reference (:class:`ReferencePPO`, below): the same update written directly in torch on the
  stacked weights: the N MLPs as ``torch.baddbmm`` over ``[N, out, in]`` weights, GAE as one loop
  over time for all agents, per-agent advantage standardisation, the TanhNormal log-probability of
  the stored actions, the clipped objective and the value loss (no entropy term: the recipes train
  without one), per-agent gradient clipping and ``torch.optim.Adam(fused=True)`` over the stacked
  parameters. ``tests/benchmarks/test_ppo_speed.py`` checks that its gradients are ClipPPOLoss's.

The ratio is ours / reference (the goal: at most 1.5); "ms per step" is an update's time divided by
its minibatch steps. Each figure is the best of ``--repeats`` timings after a warm-up, the two
taking turns in every round. Prints a table and writes ``benchmarks/results/ppo_speed.json``.
Run: ``python benchmarks/ppo_speed.py`` (about a minute on two cores; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _results import write_results
from tensordict import TensorDictBase
from torch.nn import functional as F

from torchrl_htse.experiment import make_population, ppo_settings
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.modules import LOC_BOUND, PopulationModule

RESULTS = Path(__file__).parent / "results" / "ppo_speed.json"

#: NormalParamExtractor's default scale mapping: softplus(x + inv_softplus(1 - 0.01)) + 0.01, at least 1e-4.
_SCALE_SHIFT = math.log(math.expm1(1.0 - 0.01))
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


# --- the reference -------------------------------------------------------------------------------
def stacked_mlp(x: torch.Tensor, layers: list[torch.Tensor]) -> torch.Tensor:
    """N tanh MLPs at once: ``x`` ``[N, M, F]``, ``layers`` ``[W_1, b_1, W_2, b_2, ...]`` stacked per agent."""
    pairs = list(zip(layers[::2], layers[1::2], strict=True))
    for k, (weight, bias) in enumerate(pairs):
        x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
        if k < len(pairs) - 1:
            x = x.tanh()
    return x


def tanh_normal_pre_image(action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A TanhNormal on [-1, 1]: the Gaussian value behind each action and the summed log-det of tanh."""
    x = action.clamp(-1 + 1e-6, 1 - 1e-6).atanh()
    return x, (2.0 * (math.log(2.0) - x - F.softplus(-2.0 * x))).sum(-1, keepdim=True)


def tanh_normal_log_prob(raw: torch.Tensor, pre_image: torch.Tensor, log_det: torch.Tensor) -> torch.Tensor:
    """log pi(action) of the recipes' actor from its MLP output ``raw``: loc/scale, bounded loc, TanhNormal."""
    loc, scale = raw.chunk(2, -1)
    scale = (F.softplus(scale + _SCALE_SHIFT) + 0.01).clamp_min(1e-4)
    loc = (loc / LOC_BOUND).tanh() * LOC_BOUND
    base = -((pre_image - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
    return (base.sum(-1, keepdim=True) - log_det).squeeze(-1)


class ReferencePPO:
    """The recipes' PPO update for N agents, written directly in torch on stacked weights.

    Args:
        actor: the actors' :class:`~torchrl_htse.modules.PopulationModule` (its weights are copied).
        critic: the critics' population (copied too).

    Keyword Args:
        lr, minibatch_size, num_epochs, gamma, lmbda, clip_epsilon, critic_coeff, max_grad_norm: as
            :class:`~torchrl_htse.population.PopulationPPO`'s.
        generator: draws the minibatch permutations.
    """

    def __init__(
        self,
        actor: PopulationModule,
        critic: PopulationModule,
        *,
        lr: float,
        minibatch_size: int,
        num_epochs: int,
        gamma: float,
        lmbda: float,
        clip_epsilon: float = 0.2,
        critic_coeff: float = 0.5,
        max_grad_norm: float = 0.5,
        generator: torch.Generator | None = None,
    ) -> None:
        self.actor = [p.detach().clone().requires_grad_() for p in actor.params.values(True, True)]
        self.critic = [p.detach().clone().requires_grad_() for p in critic.params.values(True, True)]
        self.params = self.actor + self.critic
        self.optimizer = torch.optim.Adam(self.params, lr=lr, fused=True)
        self.minibatch_size, self.num_epochs = minibatch_size, num_epochs
        self.gamma, self.lmbda = gamma, lmbda
        self.clip = (math.log1p(-clip_epsilon), math.log1p(clip_epsilon))
        self.critic_coeff, self.max_grad_norm = critic_coeff, max_grad_norm
        self.generator = generator

    @torch.no_grad()
    def gae(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Advantages and value targets ``[N, E, T, 1]`` of a batch ``[N, E, T]``, all agents in one loop."""
        n, e, t = batch.batch_size
        obs = torch.stack([batch["observation"], batch["next", "observation"]]).reshape(2, n, e * t, -1)
        values = stacked_mlp(obs.transpose(0, 1).reshape(n, 2 * e * t, -1), self.critic).reshape(n, 2, e, t)
        value, next_value = values.unbind(1)
        reward = batch["next", "reward"].reshape(n, e, t)
        not_terminated = (~batch["next", "terminated"]).reshape(n, e, t).float()
        not_done = (~batch["next", "done"]).reshape(n, e, t).float()
        delta = reward + self.gamma * not_terminated * next_value - value
        discount = self.gamma * self.lmbda * not_done
        advantage = torch.empty_like(delta)
        running = torch.zeros_like(delta[..., 0])
        for step in range(t - 1, -1, -1):
            running = delta[..., step] + discount[..., step] * running
            advantage[..., step] = running
        return advantage.unsqueeze(-1), (advantage + value).unsqueeze(-1)

    def losses(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-agent clipped objective and value loss ``[N]`` of a minibatch of rows ``[N, B, 12]``.

        A row is ``observation (6), pre-image of the action (2), its log-det, old log-prob, advantage,
        value target`` (see :meth:`rows`).
        """
        obs, pre_image, log_det = rows[..., :6], rows[..., 6:8], rows[..., 8:9]
        old_log_prob, advantage, target = rows[..., 9], rows[..., 10], rows[..., 11:12]
        mean, std = advantage.mean(-1, keepdim=True), advantage.std(-1, keepdim=True)
        advantage = (advantage - mean) / std.clamp_min(1e-6)
        log_weight = tanh_normal_log_prob(stacked_mlp(obs, self.actor), pre_image, log_det) - old_log_prob
        gain = torch.minimum(log_weight.exp() * advantage, log_weight.clamp(*self.clip).exp() * advantage)
        value = stacked_mlp(obs, self.critic)
        return -gain.mean(-1), self.critic_coeff * (target - value).pow(2).mean((-2, -1))

    def rows(self, batch: TensorDictBase) -> torch.Tensor:
        """The per-sample inputs of :meth:`losses`, ``[N, E * T, 12]``, GAE included."""
        n = batch.batch_size[0]
        advantage, target = self.gae(batch)
        pre_image, log_det = tanh_normal_pre_image(batch["action"])
        old_log_prob = batch["action_log_prob"].unsqueeze(-1)
        parts = [batch["observation"], pre_image, log_det, old_log_prob, advantage, target]
        return torch.cat(parts, -1).reshape(n, -1, 12)

    def clip_gradients(self) -> torch.Tensor:
        """Clips each agent's gradient (over all its parameters) to ``max_grad_norm``; returns the norms."""
        n = self.params[0].shape[0]
        grads = [p.grad for p in self.params]
        norms = torch.stack([g.reshape(n, -1).pow(2).sum(1) for g in grads]).sum(0).sqrt()
        scale = (self.max_grad_norm / (norms + 1e-6)).clamp(max=1.0)
        torch._foreach_mul_(grads, [scale.view(n, *([1] * (g.dim() - 1))) for g in grads])
        return norms

    def update(self, batch: TensorDictBase) -> None:
        """GAE, then ``num_epochs`` passes of minibatch steps over the batch ``[N, E, T]``."""
        rows = self.rows(batch)
        for _ in range(self.num_epochs):
            perm = torch.randperm(rows.shape[1], generator=self.generator)
            for idx in perm.split(self.minibatch_size):
                objective, critic = self.losses(rows[:, idx])
                self.optimizer.zero_grad(set_to_none=True)
                (objective + critic).sum().backward()
                self.clip_gradients()
                self.optimizer.step()


# --- the benchmark -------------------------------------------------------------------------------
def reference_like(ppo, cfg: HTSEConfig) -> ReferencePPO:
    """The reference of ``ppo``'s update (its weights copied) with ``cfg``'s PPO settings."""
    return ReferencePPO(ppo.actor_population, ppo.critic_population, **ppo_settings(cfg))


def best_seconds(fns: dict[str, Callable[[], None]], prepare: Callable[[], object], repeats: int) -> dict:
    """Best time of each ``fn(prepare())`` over ``repeats`` rounds after a warm-up, taking turns in each round."""
    for fn in fns.values():
        fn(prepare())
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, fn in fns.items():
            arg = prepare()
            start = time.perf_counter()
            fn(arg)
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def measure(num_agents: int, repeats: int, steps: int | None) -> dict:
    """One row of the table: both updates on one collected batch of ``num_agents`` agents."""
    torch.manual_seed(0)
    overrides = {} if steps is None else {"steps_per_iteration": steps}
    cfg = HTSEConfig.for_task("point", num_agents=num_agents, **overrides)
    population = make_population(cfg)
    batch = next(iter(population.collector))
    population.collector.shutdown()
    torch.set_num_threads(1)  # the collector resets it when it stops
    batch.names = None
    ppo = population.ppo
    reference = reference_like(ppo, cfg)
    best = best_seconds({"ours": ppo.update, "reference": reference.update}, batch.clone, repeats)
    samples = cfg.envs_per_agent * cfg.steps_per_iteration
    minibatch_steps = cfg.ppo_epochs * math.ceil(samples / cfg.minibatch_size)
    return {
        "num_agents": num_agents,
        "envs_per_agent": cfg.envs_per_agent,
        "steps_per_iteration": cfg.steps_per_iteration,
        "minibatch_steps": minibatch_steps,
        "fused_path": getattr(ppo, "_fused", None) is not None,
        "ours_s": best["ours"],
        "reference_s": best["reference"],
        "ours_ms_per_step": 1e3 * best["ours"] / minibatch_steps,
        "reference_ms_per_step": 1e3 * best["reference"] / minibatch_steps,
        "ratio": best["ours"] / best["reference"],
    }


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 20, 50], help="population sizes N")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per figure (best of)")
    parser.add_argument("--output", type=Path, default=RESULTS, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="smoke run: N = 2, 8 steps, one repeat")
    args = parser.parse_args(argv)
    steps = None
    if args.quick:
        args.agents, args.repeats, steps = [2], 1, 8
    torch.set_num_threads(1)
    rows = []
    print(
        f"{'N':>3} | {'ours s':>7} {'ref s':>7} | {'ours ms/step':>12} {'ref ms/step':>11} | {'ours/ref':>8}"
    )
    for n in args.agents:
        row = measure(n, args.repeats, steps)
        rows.append(row)
        print(
            f"{n:>3} | {row['ours_s']:>7.3f} {row['reference_s']:>7.3f} | {row['ours_ms_per_step']:>12.2f} "
            f"{row['reference_ms_per_step']:>11.2f} | {row['ratio']:>8.2f}",
            flush=True,
        )
    write_results(
        args.output,
        "ppo_speed",
        rows,
        goal="ours / reference <= 1.5",
        statistic="best of repeats, interleaved",
        repeats=args.repeats,
        recipe="HTSEConfig.for_task('point') with make_policy_nets agents",
    )
    return rows


if __name__ == "__main__":
    main()
