"""The zoo file: a population's agents, with what its evaluation measured of them, in one file.

:func:`export_population` writes it, :func:`load_population` reads it back as ready TorchRL actors; the
recipes' :meth:`~torchrl_htse.experiment.PopulationReport.write_zoo` writes ``zoo.pt`` with it. The public
home of these names is :mod:`torchrl_htse.zoo`, which adds rebuilding a zoo from a run directory.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_htse.modules import make_population_actor
from torchrl_htse.tasks import Task, resolve_task

from ._evaluation import Evaluation, evaluate_population
from ._factories import Population
from ._rundir import atomic_write_bytes

#: Version of the zoo file layout; :func:`load_population` refuses others.
ZOO_VERSION = 2


@dataclass
class ZooAgent:
    """One policy of a zoo, with what its run measured of it."""

    index: int  #: its slot in the population
    net: TensorDictModuleBase  #: ``observation -> (loc, scale)``
    actor: TensorDictModuleBase  #: a ready sampling actor (deterministic under ``ExplorationType.DETERMINISTIC``)
    return_: float  #: its return in the run's deterministic evaluation
    success: bool | None  #: whether it succeeded there (None where the task has no success test)
    route: str | None  #: its route class or style there (None where the task has none)
    z: list[float] | None  #: HTSE's code of the agent (None for the baselines)
    trajectory: torch.Tensor  #: its behaviour ``[T, D]`` in that evaluation (padded after the episode)
    length: int  #: the valid steps of ``trajectory``
    embedding: (
        list[float] | None
    )  #: its behaviour embedding there (HTSE's selection embedding), where recorded


@dataclass
class Zoo:
    """A loaded zoo: the agents, the task's name and specs, and where the recorded numbers came from."""

    agents: list[ZooAgent]
    task_name: str
    action_spec: TensorSpec
    observation_spec: TensorSpec
    eval_seed: int  #: the seed of the evaluation whose returns are recorded
    iteration: int | None  #: the training iteration of the agents (None where not recorded)
    metadata: dict[str, Any]
    task_options: dict[
        str, Any
    ]  #: the options that rebuild the task with its name (a gym id's keys and kwargs)

    @property
    def task(self) -> Task:
        """The task, where this process knows its name: a registered task, or a gym id (with its recorded options)."""
        return resolve_task(self.task_name, **self.task_options)

    def population_actor(self) -> TensorDictModuleBase:
        """All agents as one population actor (``[N, ...]`` batches), as they ran in the run."""
        return make_population_actor([agent.net for agent in self.agents], self.action_spec)

    def evaluate(self, seed: int | None = None, *, task: Task | None = None) -> Evaluation:
        """A deterministic evaluation of every agent, as the run made it: on :attr:`eval_seed` it gives the
        recorded returns (:class:`~torchrl_htse.experiment.Evaluation`, with the full rollout).

        Args:
            seed: the evaluation's seed (default: :attr:`eval_seed`).

        Keyword Args:
            task: the task (default: :attr:`task`; give it for a task this process has not registered).
        """
        from torchrl_htse.collectors import PopulationCollector

        task = task or self.task
        seed = self.eval_seed if seed is None else seed
        n = len(self.agents)
        collector = PopulationCollector(
            task.build((n, 1)),
            self.population_actor(),
            frames_per_batch=n,
            eval_env=task.build((n, 1), seed, in_worker=task.one_simulation_per_process),
            eval_steps=task.max_steps,
        )
        try:
            return evaluate_population(collector, task, seed=seed)
        finally:
            collector.shutdown()


def export_population(
    population: Population,
    path: str | Path,
    *,
    task: Task,
    evaluation: Evaluation | None = None,
    eval_seed: int,
    z: torch.Tensor | None = None,
    embedding: torch.Tensor | None = None,
    iteration: int | None = None,
    task_options: dict[str, Any] | None = None,
    **metadata: Any,
) -> Path:
    """Write ``population``'s agents as one self-contained file (atomically).

    Args:
        population: the population (its collector holds the agents).
        path: the file to write (``zoo.pt`` in a run directory).

    Keyword Args:
        task: the task the population ran on.
        evaluation: a deterministic evaluation of these agents (made here with ``eval_seed`` when omitted).
        eval_seed: the seed of that evaluation, recorded so a user can reproduce the returns.
        z: HTSE's codes ``[N, d]``, recorded per agent.
        embedding: behaviour embeddings ``[N, e]`` of the agents in ``evaluation``, recorded per agent.
        iteration: the training iteration the agents are from.
        task_options: what rebuilds ``task`` from its name with :func:`~torchrl_htse.tasks.resolve_task`
            (a gym id's keys and kwargs: ``PopulationConfig.task_options``).
        **metadata: anything else to record (JSON-able).
    """
    collector = population.collector
    if evaluation is None:
        evaluation = evaluate_population(collector, task, seed=eval_seed)
    stacked = collector.population
    env = collector.eval_env
    agents = []
    for i in range(stacked.num_agents):
        agents.append(
            {
                "index": i,
                "net": stacked.agent_module(i),
                "return": float(evaluation.returns[i]),
                "success": None if evaluation.reached_goal is None else bool(evaluation.reached_goal[i]),
                "route": evaluation.route_name_of(i),
                "z": None if z is None else z[i].tolist(),
                "trajectory": evaluation.positions[i].clone(),
                "length": int(evaluation.lengths[i]),
                "embedding": None if embedding is None else embedding[i].tolist(),
            }
        )
    payload = {
        "version": ZOO_VERSION,
        "task": task.name,
        "task_options": dict(task_options or {}),
        "eval_seed": int(eval_seed),
        "iteration": None if iteration is None else int(iteration),
        "action_spec": env.action_spec_unbatched,
        "observation_spec": env.observation_spec_unbatched,
        "agents": agents,
        "metadata": json.loads(json.dumps(metadata, default=str)),
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


def load_population(path: str | Path) -> Zoo:
    """The zoo written by :func:`export_population`: ready actors and what the run measured of each.

    Raises:
        ValueError: naming the file, if it is not a zoo of this version.
    """
    path = Path(path)
    try:
        payload = torch.load(path, weights_only=False)
    except Exception as error:
        raise ValueError(f"{path} cannot be read as a zoo ({type(error).__name__}: {error})") from error
    if not isinstance(payload, dict) or payload.get("version") != ZOO_VERSION:
        raise ValueError(f"{path} is not a zoo of version {ZOO_VERSION} (written by export_population)")
    agents = []
    for record in payload["agents"]:
        actor = make_population_actor([record["net"]], payload["action_spec"])
        agents.append(
            ZooAgent(
                index=record["index"],
                net=record["net"],
                actor=_SingleAgent(actor),
                return_=record["return"],
                success=record["success"],
                route=record["route"],
                z=record["z"],
                trajectory=record["trajectory"],
                length=record["length"],
                embedding=record["embedding"],
            )
        )
    return Zoo(
        agents=agents,
        task_name=payload["task"],
        task_options=payload["task_options"],
        action_spec=payload["action_spec"],
        observation_spec=payload["observation_spec"],
        eval_seed=payload["eval_seed"],
        iteration=payload["iteration"],
        metadata=payload["metadata"],
    )


class _SingleAgent(TensorDictModuleBase):
    """One agent as a plain actor: the population actor of one, on inputs without an agent dimension."""

    def __init__(self, population_actor: TensorDictModuleBase) -> None:
        super().__init__()
        self.population_actor = population_actor
        self.in_keys = population_actor.in_keys
        self.out_keys = population_actor.out_keys

    def forward(self, tensordict):
        out = self.population_actor(tensordict.unsqueeze(0))
        return tensordict.update(out.squeeze(0))
