"""Factories shared by the population recipes: task environments and a PPO population around given actor nets."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import BatchSizeTransform, Compose, EnvBase, ParallelEnv, Transform, TransformedEnv
from torchrl.modules import MLP, ValueOperator

from torchrl_htse.collectors import PopulationCollector, PopulationModule, make_population_actor
from torchrl_htse.envs import MAZE_LAYOUT, POINT_LAYOUT, IntersectionEnv, MazeEnv, NavigationEnv, PointEnv
from torchrl_htse.population import PopulationPPO

from ._config import TASKS, PopulationConfig

_TASK_ENVS: dict[str, type[NavigationEnv]] = {"point": PointEnv, "maze": MazeEnv}

#: How the recipes run the intersection task: env steps of 0.3 s (3 SUMO steps of 0.1 s, each checked
#: for collisions), so that the embedding model's T = 30 steps cover the approach and the crossing,
#: and episodes of at most 80 steps (24 s: time to wait for the last crossing car and still reach the goal).
INTERSECTION_TASK: dict[str, int | float] = {"step_length": 0.1, "frame_skip": 3, "max_steps": 80}

#: Tasks whose simulator runs once per process (libsumo): :func:`make_population` builds their
#: evaluation environment in a worker process. Collection keeps this process's simulation: measured on
#: 2 cores with N = 10, E = 16, 160 steps per iteration, in-process collection ran at 19k frames/s and
#: ``PopulationCollector(num_workers=2)`` (evaluation here) at 9.5k; one evaluation episode of ``[10, 1]``
#: copies took 0.28 s in the worker against 0.25 s in this process.
ONE_SIMULATION_PER_PROCESS: tuple[str, ...] = ("intersection",)


def _reshape(tensordict: TensorDictBase, shape: tuple[int, ...]) -> TensorDictBase:
    return tensordict.reshape(shape)


class _StepWholeBatch(Transform):
    """Drops the partial-step mask (``"_step"``) on its way to a one-worker ParallelEnv.

    ``rollout(..., break_when_all_done=True)`` asks to step only the copies that are not done yet, and a
    ParallelEnv can only leave out whole workers. Our task envs step every copy anyway (the batch is
    one simulation) and the collector masks what comes after an episode's end, so the worker steps
    its whole batch, as the same env does in this process.
    """

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.pop("_step", None)
        return tensordict


def _max_steps(task: str) -> int:
    if task == "intersection":
        return INTERSECTION_TASK["max_steps"]
    return {"point": POINT_LAYOUT, "maze": MAZE_LAYOUT}[task].max_steps


def make_task_env(
    task: str, num_envs: int | tuple[int, ...], seed: int | None = None, *, in_worker: bool = False
) -> EnvBase:
    """The batched environment of ``task`` (``"point"``, ``"maze"`` or ``"intersection"``).

    The intersection runs as :data:`INTERSECTION_TASK` says (its ``dt`` is 0.3 s). libsumo allows
    one simulation per process, so a process holds one live intersection environment; with
    ``in_worker=True`` the environment is built and stepped in a worker process instead (a
    :class:`~torchrl.envs.ParallelEnv` of one worker given a plain callable, reshaped back to
    ``num_envs``), which lets a second one live beside this process's own.

    Args:
        task: one of :data:`TASKS`.
        num_envs: batch size, an int or a shape such as ``(agents, envs_per_agent)``.
        seed: seed of the environment.

    Keyword Args:
        in_worker: build and step the environment in a worker process.

    Examples:
        >>> make_task_env("maze", (2, 3), seed=0).batch_size
        torch.Size([2, 3])
        >>> env = make_task_env("intersection", (2, 1), seed=0)  # SUMO starts at the first reset
        >>> env.batch_size, round(env.dt, 2), env.max_steps
        (torch.Size([2, 1]), 0.3, 80)
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if in_worker:
        shape = (num_envs,) if isinstance(num_envs, int) else tuple(num_envs)
        worker = ParallelEnv(1, partial(make_task_env, task, shape, seed), mp_start_method="spawn")
        env = TransformedEnv(
            worker, Compose(BatchSizeTransform(reshape_fn=partial(_reshape, shape=shape)), _StepWholeBatch())
        )
        env.max_steps = _max_steps(task)  # the worker's episode length, without asking the worker
        return env
    if task == "intersection":
        return IntersectionEnv(num_envs, seed=seed, **INTERSECTION_TASK)
    return _TASK_ENVS[task](num_envs, seed=seed)


@dataclass
class Population:
    """The pieces of a PPO population: sampling actor, critics, collector and learner."""

    actor: TensorDictModuleBase
    critic: PopulationModule
    collector: PopulationCollector
    ppo: PopulationPPO

    def state_dict(self) -> dict:
        """For checkpoints: every agent's actor and critic, the optimiser, the minibatch generator, and the
        collector (with the simulation mid-episode where the task can snapshot it, so a resumed run goes
        on exactly as an unbroken one)."""
        state = {"ppo": self.ppo.state_dict(), "optimizer": self.ppo.optimizer.state_dict()}
        if self.ppo.generator is not None:
            state["minibatch_generator"] = self.ppo.generator.get_state()
        state["collector"] = self.collector.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.ppo.load_state_dict(state["ppo"])
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        if self.ppo.generator is not None and "minibatch_generator" in state:
            self.ppo.generator.set_state(state["minibatch_generator"])
        if "collector" in state:
            self.collector.load_state_dict(state["collector"])
        self.collector.update_policy_weights_()


def make_critics(
    num_agents: int, observation_dim: int, num_cells: Sequence[int] = (64, 64)
) -> PopulationModule:
    """N value networks (MLP, ``observation -> state_value``) stacked for one vmapped call."""
    return PopulationModule(
        [
            ValueOperator(
                MLP(in_features=observation_dim, out_features=1, num_cells=list(num_cells)), ["observation"]
            )
            for _ in range(num_agents)
        ]
    )


def make_population(cfg: PopulationConfig, nets: Sequence[TensorDictModuleBase]) -> Population:
    """A population of ``len(nets)`` PPO agents on ``cfg.env``, one loc/scale network each.

    Collection runs on ``[N, E]`` environments seeded from ``cfg.seed``; deterministic evaluation runs on
    its own ``[N, 1]`` environment seeded from ``cfg.seed + 1`` (in a worker process for the tasks of
    :data:`ONE_SIMULATION_PER_PROCESS`: the intersection's collection keeps this process's one SUMO
    simulation, and evaluation, a few short rollouts per selection interval, pays the inter-process step).
    """
    n = len(nets)
    if n != cfg.num_agents:
        raise ValueError(f"nets must hold num_agents = {cfg.num_agents} networks, got {n}")
    env = make_task_env(cfg.env, (n, cfg.envs_per_agent), seed=cfg.seed)
    actor = make_population_actor(nets, env.action_spec_unbatched)
    critic = make_critics(n, env.observation_spec["observation"].shape[-1])
    ppo = PopulationPPO(
        actor,
        critic,
        lr=cfg.lr,
        minibatch_size=cfg.minibatch_size,
        num_epochs=cfg.ppo_epochs,
        gamma=cfg.gamma,
        lmbda=cfg.gae_lambda,
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    collector = PopulationCollector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_iteration,
        eval_env=partial(
            make_task_env, cfg.env, (n, 1), cfg.seed + 1, in_worker=cfg.env in ONE_SIMULATION_PER_PROCESS
        ),
    )
    return Population(actor=actor, critic=critic, collector=collector, ppo=ppo)
