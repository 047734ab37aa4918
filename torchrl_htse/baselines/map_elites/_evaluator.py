"""Flat parameter vectors of the population's policy network in, one graded deterministic episode each out."""

from __future__ import annotations

from functools import partial

import numpy as np
import torch

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.experiment import Evaluation, PopulationConfig, grade_rollout, make_policy_nets
from torchrl_htse.modules import PopulationModule, make_population_actor


def final_behaviour(evaluation: Evaluation) -> torch.Tensor:
    """The behaviour at the last valid step of each agent's episode, ``[N, D]``: the descriptor."""
    return evaluation.positions[torch.arange(len(evaluation.lengths)), evaluation.lengths - 1]


class PolicyEvaluator:
    """Evaluates ``batch`` policies given as flat parameter vectors, all at once on one ``[batch, 1]`` environment.

    The policies are ``cfg.task``'s loc/scale networks (:func:`~torchrl_htse.experiment.make_policy_nets`, the
    architecture the PPO methods train), stacked in one :class:`~torchrl_htse.modules.PopulationModule`; an
    evaluation writes the vectors into the stack and plays one deterministic episode per policy (the mean
    action, through the same TanhNormal squashing), graded as every method's evaluations are
    (:func:`~torchrl_htse.experiment.grade_rollout`).

    Args:
        cfg: the population settings (``env``, ``max_action_scale``); ``num_agents`` is replaced by ``batch``.
        batch: policies per evaluation.
        seed: seed of the evaluation environment; each call may reseed it.

    Examples:
        >>> from torchrl_htse.experiment import PopulationConfig
        >>> evaluator = PolicyEvaluator(PopulationConfig(env="point"), batch=3, seed=0)
        >>> solutions = evaluator.fresh_solutions(3, torch.Generator().manual_seed(0))
        >>> ev = evaluator.evaluate(solutions, seed=1)
        >>> solutions.shape == (3, evaluator.solution_dim), ev.returns.shape, final_behaviour(ev).shape
        (True, torch.Size([3]), torch.Size([3, 2]))
        >>> evaluator.close()
    """

    def __init__(self, cfg: PopulationConfig, batch: int, seed: int) -> None:
        if not isinstance(batch, int) or batch < 1:
            raise ValueError(f"batch must be a positive int, got {batch!r}")
        self.cfg = cfg
        self.task = cfg.task
        self.batch = batch
        nets = make_policy_nets(_with_agents(cfg, batch))
        self.population = PopulationModule(nets)
        build = partial(self.task.build, (batch, 1), seed, in_worker=self.task.one_simulation_per_process)
        probe = self.task.build((1, 1))
        action_spec = probe.action_spec_unbatched
        probe.close()
        self.actor = make_population_actor(self.population, action_spec)
        self.collector = PopulationCollector(
            build, self.actor, frames_per_batch=batch, eval_env=build, eval_steps=self.task.max_steps
        )
        self._leaves = list(self.population.params.data.items(include_nested=True, leaves_only=True))
        self.solution_dim = sum(leaf[0].numel() for _, leaf in self._leaves)

    def fresh_solutions(self, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``count`` freshly initialised networks (PyTorch's default initialisation) as vectors ``[count, D]``."""
        with torch.random.fork_rng():
            if generator is not None:
                torch.manual_seed(int(torch.randint(0, 2**31 - 1, (), generator=generator)))
            nets = make_policy_nets(_with_agents(self.cfg, count))
        stacked = PopulationModule(nets).params.data
        return torch.cat([stacked.get(key).reshape(count, -1) for key, _ in self._leaves], dim=-1).to(
            torch.float64
        )

    @torch.no_grad()
    def load(self, solutions: torch.Tensor | np.ndarray) -> None:
        """Write ``solutions [batch, D]`` into the stacked networks."""
        flat = torch.as_tensor(solutions)
        if flat.shape != (self.batch, self.solution_dim):
            raise ValueError(
                f"solutions must have shape {(self.batch, self.solution_dim)}, got {tuple(flat.shape)}"
            )
        if not torch.isfinite(flat).all():
            raise ValueError("solutions must be finite; got NaN or inf")
        offset = 0
        for _, leaf in self._leaves:
            size = leaf[0].numel()
            leaf.copy_(flat[:, offset : offset + size].reshape(leaf.shape))
            offset += size

    def evaluate(self, solutions: torch.Tensor | np.ndarray, *, seed: int | None = None) -> Evaluation:
        """Load ``solutions`` and grade one deterministic episode of each."""
        self.load(solutions)
        self.collector.update_policy_weights_()
        return grade_rollout(self.collector.evaluate(seed=seed), self.task)

    def close(self) -> None:
        self.collector.shutdown()


def _with_agents(cfg: PopulationConfig, num_agents: int) -> PopulationConfig:
    from dataclasses import replace

    return replace(cfg, num_agents=num_agents)
