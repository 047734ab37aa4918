"""The zoo file: a population's agents, with what its evaluation measured of them, in one file.

:func:`export_population` writes it, :func:`load_population` reads it back as ready TorchRL actors; the
recipes' :meth:`~torchrl_htse.experiment.PopulationReport.write_zoo` writes ``zoo.pt`` with it. The public
home of these names is :mod:`torchrl_htse.zoo`, which adds rebuilding a zoo from a run directory.

The file carries the SHA-256 of what it holds, as checkpoints do (there beside the file: a zoo travels
alone): ``torch.save`` of ``{"format": "torchrl_htse zoo", "version": 3, "sha256": ..., "payload": ...}``,
the payload being the bytes (a ``uint8`` tensor) of the ``torch.save`` of the agents and their records.
:func:`load_population` checks the digest before it unpickles the payload and refuses a file that does not
match it. A zoo of version 2 (written before zoos carried a digest) still loads, with a
:class:`UncheckedZooWarning`: export it again to add one.
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase

from torchrl_htse.modules import make_population_actor
from torchrl_htse.tasks import Task, resolve_task
from torchrl_htse.tasks._task import close_env

from ._evaluation import Evaluation, evaluate_population
from ._factories import Population
from ._rundir import atomic_write_bytes, sha256_hex

#: Version of the zoo file layout; :func:`load_population` refuses others (but loads version 2, unchecked).
ZOO_VERSION = 3
#: The zoo files written before they carried a SHA-256: loaded with an :class:`UncheckedZooWarning`.
UNCHECKED_ZOO_VERSION = 2
ZOO_FORMAT = "torchrl_htse zoo"


class UncheckedZooWarning(UserWarning):
    """A zoo file without a SHA-256 (version 2) was loaded: nothing says it is the file that was written."""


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
            task: the task (default: :attr:`task`; give it for a task this process has not registered). Its
                observations and actions must have the shapes the agents were trained on.

        Raises:
            ValueError: naming ``task``, if its observation or action shapes are not the zoo's.
        """
        from torchrl_htse.collectors import PopulationCollector

        if task is not None and not isinstance(task, Task):
            raise ValueError(f"task must be a torchrl_htse.tasks.Task, got {type(task).__name__}")
        task = task or self.task
        seed = self.eval_seed if seed is None else seed
        n = len(self.agents)
        env = task.build((n, 1))
        mismatch = self._spec_mismatch(env)
        if mismatch:
            close_env(env)
            raise ValueError(
                f"task: the zoo's agents were trained on {self.task_name!r}, and task {task.name!r} gives "
                f"{mismatch}: evaluate them on a task with the observations and actions they were trained on"
            )
        collector = PopulationCollector(
            env,
            self.population_actor(),
            frames_per_batch=n,
            eval_env=task.build((n, 1), seed, in_worker=task.one_simulation_per_process),
            eval_steps=task.max_steps,
        )
        try:
            return evaluate_population(collector, task, seed=seed)
        finally:
            collector.shutdown()

    def _spec_mismatch(self, env: EnvBase) -> str:
        """What of ``env``'s observations (those the agents read) and actions differs from the zoo's, or ''."""
        wrong = []
        observation_spec = env.observation_spec_unbatched
        for key in dict.fromkeys(key for agent in self.agents for key in agent.net.in_keys):
            ours, theirs = self.observation_spec.get(key, None), observation_spec.get(key, None)
            if ours is not None and (theirs is None or theirs.shape != ours.shape):
                found = "none" if theirs is None else list(theirs.shape)
                wrong.append(f"observation {key!r} of shape {found}, not {list(ours.shape)}")
        if env.action_spec_unbatched.shape != self.action_spec.shape:
            wrong.append(
                f"actions of shape {list(env.action_spec_unbatched.shape)}, not {list(self.action_spec.shape)}"
            )
        return "; ".join(wrong)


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
    data = buffer.getvalue()
    outer = io.BytesIO()
    torch.save(
        {
            "format": ZOO_FORMAT,
            "version": ZOO_VERSION,
            "sha256": sha256_hex(data),
            "payload": torch.frombuffer(bytearray(data), dtype=torch.uint8),
        },
        outer,
    )
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"path must be the zoo file to write, e.g. {path / 'zoo.pt'}; {path} is a folder")
    try:
        return atomic_write_bytes(path, outer.getvalue())
    except OSError as error:
        raise ValueError(f"{path} cannot be written ({error.strerror or error})") from None


def _read_zoo(path: Path) -> dict[str, Any]:
    """The payload of the zoo file ``path``, its SHA-256 checked (or unchecked, with a warning, for version 2)."""
    try:
        data = path.read_bytes()
        try:  # the outer record holds only a str, ints and a uint8 tensor: nothing to execute
            outer = torch.load(io.BytesIO(data), weights_only=True)
        except Exception:  # a zoo of version 2 pickles the agents' modules at the top level
            outer = torch.load(io.BytesIO(data), weights_only=False)
    except Exception as error:
        raise ValueError(f"{path} cannot be read as a zoo ({type(error).__name__}: {error})") from error
    if isinstance(outer, dict) and outer.get("format") == ZOO_FORMAT and outer.get("version") == ZOO_VERSION:
        stored = outer.get("payload")
        if not isinstance(stored, torch.Tensor) or stored.dtype != torch.uint8:
            raise ValueError(
                f"{path} is a damaged zoo: its payload is not the bytes export_population writes"
            )
        payload_bytes = stored.numpy().tobytes()
        digest = sha256_hex(payload_bytes)
        if digest != outer.get("sha256"):
            raise ValueError(
                f"{path} does not match the SHA-256 it carries (recorded {str(outer.get('sha256'))[:12]}..., "
                f"its content {digest[:12]}...): the file is corrupted (a partial copy or download?); copy it "
                "again, or export it again with python -m torchrl_htse.zoo export RUN_DIR"
            )
        try:
            payload = torch.load(io.BytesIO(payload_bytes), weights_only=False)
        except Exception as error:
            raise ValueError(f"{path} cannot be read as a zoo ({type(error).__name__}: {error})") from error
    elif isinstance(outer, dict) and outer.get("version") == UNCHECKED_ZOO_VERSION and "agents" in outer:
        warnings.warn(
            f"{path} is a zoo of version {UNCHECKED_ZOO_VERSION}, written before zoos carried a SHA-256: it is "
            "loaded unchecked (a corrupted copy would go unnoticed); export it again with "
            "python -m torchrl_htse.zoo export RUN_DIR to add one",
            UncheckedZooWarning,
            stacklevel=3,
        )
        payload = outer
    else:
        raise ValueError(f"{path} is not a zoo of version {ZOO_VERSION} (written by export_population)")
    if not isinstance(payload, dict) or "agents" not in payload:
        raise ValueError(f"{path} is not a zoo of version {ZOO_VERSION} (written by export_population)")
    return payload


def load_population(path: str | Path) -> Zoo:
    """The zoo written by :func:`export_population`: ready actors and what the run measured of each.

    Raises:
        ValueError: naming the file, if it is not a zoo of this version, or it does not match the SHA-256 it
            carries (a corrupted file).

    Warns:
        UncheckedZooWarning: for a zoo of version 2, which carries no SHA-256 (it loads unchecked).
    """
    path = Path(path)
    payload = _read_zoo(path)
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
