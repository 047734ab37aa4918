"""PopulationCollector: a TorchRL collector for N agents on an environment batch of shape [N, E]."""

from __future__ import annotations

import functools
import math
import sys
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDictBase, pad
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.collectors.utils import split_trajectories
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_htse._keys import AGENT, MASK, TRAJ_IDS
from torchrl_htse._validation import check_positive_int
from torchrl_htse.modules._population import find_population_module

from ._env import as_population_env, population_env_factory, static_max_steps

__all__ = ["BACKENDS", "PopulationCollector"]

#: Where :class:`PopulationCollector`'s workers run.
BACKENDS: tuple[str, ...] = ("multiprocessing", "ray")


class PopulationCollector(BaseCollector):
    """Collects data for a population of N agents with one policy call per step for all of them.

    The environment has batch size ``[N, E]`` (E environments per agent; ``[N]`` means E = 1, and a
    flat ``[N * E]`` is reshaped agent-major), and entry ``i`` of its leading dimension belongs to
    agent ``i``. The policy holds the agents'
    stacked parameters in a :class:`PopulationModule` (see :func:`make_population_actor`), so each
    step costs one vectorised network call and one sampling call for the whole population.

    Collection itself is TorchRL's: a :class:`~torchrl.collectors.Collector` in this process, or a
    :class:`~torchrl.collectors.MultiSyncCollector` when ``num_workers > 1`` (every worker runs the
    whole population on its own ``[N, E_w]`` environment and the batches are joined along the
    environment dimension). ``frames_per_batch``, ``total_frames``, iteration,
    :meth:`update_policy_weights_`, :meth:`set_seed`, :meth:`state_dict` and :meth:`shutdown`
    behave as there. Every batch has a leading agent dimension, ``[N, E, T]``
    (``E = num_workers * E_w`` with workers), and an ``"agent"`` entry holding the agent index.

    Per-agent operations for the meta controller: :meth:`get_agent`, :meth:`set_agent`,
    :meth:`reset_agent` (their changes reach the next batch, worker processes included), and
    :meth:`evaluate`, a deterministic rollout of all agents that returns their trajectories.

    On a machine with few cores, call ``torch.set_num_threads(1)`` in the collecting (and training)
    process: the small batched matrix products of a vmapped population slow down several-fold when
    torch's threads compete with the physics threads or other processes.

    Args:
        create_env_fn: an environment of batch size ``[N]``, ``[N, E]`` or ``[N * E]`` (reshaped
            agent-major by :func:`as_population_env`), or a callable returning one. With ``num_workers > 1`` it must be a picklable callable (a top-level function or a
            :func:`functools.partial` of one), called once per worker and once here to check
            shapes; that copy is kept as the evaluation environment.
        policy: a TensorDict module (usually from :func:`make_population_actor`) containing exactly
            one :class:`PopulationModule`, the one the per-agent operations act on.

    Keyword Args:
        frames_per_batch: frames per yielded batch, over all agents; a multiple of the number of
            environments (``N * E``, times ``num_workers``).
        total_frames: frames to collect before iteration stops; ``-1`` (default) never stops.
        num_workers: worker processes; ``None`` or 1 collects in this process. Call
            :meth:`set_seed` so that the workers' environments differ (or give one factory per worker).
        backend: where the workers run: ``"multiprocessing"`` (default; TorchRL's
            :class:`~torchrl.collectors.MultiSyncCollector`, on this machine) or ``"ray"`` (TorchRL's
            :class:`~torchrl.collectors.distributed.RayCollector`: each worker a Ray actor with its own
            environment, anywhere on a Ray cluster, fed the current weights by :meth:`update_policy_weights_`;
            one worker is enough to move the simulation off this process).
            Batches have the same ``[N, E, T]`` layout either way.
        ray_address: the Ray cluster to join with ``backend="ray"`` (``"auto"``, ``"ray://host:10001"``,
            ``"host:6379"``); None joins the one this process already has, or starts a local one.
        worker_cpus: CPUs each Ray worker asks for (``backend="ray"``).
        split_trajs: if ``True``, each agent's batch is split into zero-padded trajectories and the
            batch has shape ``[N, max_trajs, max_len]`` with a ``("collector", "mask")`` entry.
        eval_env: the environment :meth:`evaluate` runs on (batch ``[N]`` or ``[N, E']``), or a
            callable making it. Defaults to the kept copy (workers) or a new ``create_env_fn()``
            made on first use; required when ``create_env_fn`` is an environment instance.
        eval_steps: the most steps of an evaluation rollout (:meth:`evaluate`); defaults to the evaluation
            environment's ``max_steps`` where it defines one.
        agent_key: where to write the agent index. Defaults to ``"agent"``.
        exploration_type: exploration mode while collecting. Defaults to ``RANDOM`` (sampling).
        **collector_kwargs: passed on to TorchRL's collector (e.g. ``max_frames_per_traj``,
            ``reset_at_each_iter``, ``init_random_frames``, ``postproc``, ``device``).

    Raises:
        ValueError: if the policy holds no (or several) :class:`PopulationModule`, the environment's
            leading batch dimension is not N, ``frames_per_batch`` is not a multiple of the number
            of environments, or ``num_workers`` is invalid.

    Examples:
        >>> from torch import nn
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl_htse.collectors import PopulationCollector
        >>> from torchrl_htse.modules import make_population_actor
        >>> from torchrl_htse.envs import PointEnv
        >>> N, E = 3, 4
        >>> env = PointEnv((N, E), seed=0)
        >>> def make_net():
        ...     mlp = nn.Sequential(nn.Linear(6, 4), NormalParamExtractor())
        ...     return TensorDictModule(mlp, ["observation"], ["loc", "scale"])
        >>> actor = make_population_actor([make_net() for _ in range(N)], env.action_spec_unbatched)
        >>> collector = PopulationCollector(
        ...     env, actor, frames_per_batch=N * E * 5, total_frames=N * E * 10,
        ...     eval_env=PointEnv((N, 1), seed=0),
        ... )
        >>> for data in collector:
        ...     print(data.batch_size, data["agent"][:, 0, 0].tolist())
        torch.Size([3, 4, 5]) [0, 1, 2]
        torch.Size([3, 4, 5]) [0, 1, 2]
        >>> collector.reset_agent(1)  # agent 1 starts afresh; the next batch uses its new weights
        >>> collector.evaluate(8)["next", "position"].shape  # deterministic rollout of every agent
        torch.Size([3, 1, 8, 2])
        >>> collector.shutdown()
    """

    def __init__(
        self,
        create_env_fn: EnvBase | Callable[[], EnvBase],
        policy: TensorDictModuleBase,
        *,
        frames_per_batch: int,
        total_frames: int = -1,
        num_workers: int | None = None,
        backend: str = "multiprocessing",
        ray_address: str | None = None,
        worker_cpus: float = 1.0,
        split_trajs: bool = False,
        eval_env: EnvBase | Callable[[], EnvBase] | None = None,
        eval_steps: int | None = None,
        agent_key: str = AGENT,
        exploration_type: ExplorationType = ExplorationType.RANDOM,
        **collector_kwargs: Any,
    ) -> None:
        super().__init__()
        self.population = find_population_module(policy, name="policy")
        self.policy = policy
        self.num_agents = self.population.num_agents
        self.agent_key = agent_key
        self.split_trajs = bool(split_trajs)
        self.total_frames = total_frames
        self.requested_frames_per_batch = frames_per_batch
        self.frames_per_batch = frames_per_batch
        self.closed = True
        if num_workers is None:
            num_workers = 1
        if not isinstance(num_workers, int) or isinstance(num_workers, bool) or num_workers < 1:
            raise ValueError(f"num_workers: expected None or a positive integer, got {num_workers!r}.")
        self.num_workers = num_workers
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}.")
        if not (isinstance(worker_cpus, int | float) and worker_cpus > 0):
            raise ValueError(f"worker_cpus: expected a positive number, got {worker_cpus!r}.")
        self.backend = backend
        self._remote = num_workers > 1 or backend == "ray"  # collection outside this process
        self._ray_address = ray_address
        self._worker_cpus = float(worker_cpus)
        self.eval_steps = None if eval_steps is None else check_positive_int("eval_steps", eval_steps)
        for name in ("split_trajs", "cat_results", "create_env_kwargs", "policy_factory"):
            if name in collector_kwargs:
                raise ValueError(
                    f"{name}: not accepted here (the population collector sets it itself); "
                    "see PopulationCollector's arguments."
                )
        collector_kwargs.setdefault("auto_register_policy_transforms", False)

        self._owned_envs: list[EnvBase] = []
        self._eval_env_arg = eval_env
        self._eval_env: EnvBase | None = None
        self._create_env_fn = create_env_fn

        try:
            self._build(
                create_env_fn, policy, frames_per_batch, total_frames, exploration_type, collector_kwargs
            )
        except Exception:
            for env in self._owned_envs:
                if not env.is_closed:
                    env.close()
            raise
        self.closed = False

    def _build(
        self,
        create_env_fn: EnvBase | Callable[[], EnvBase],
        policy: TensorDictModuleBase,
        frames_per_batch: int,
        total_frames: int,
        exploration_type: ExplorationType,
        collector_kwargs: dict[str, Any],
    ) -> None:
        """Makes the environment(s) and TorchRL's collector (in-process or with workers)."""
        num_workers = self.num_workers
        eval_env = self._eval_env_arg
        if not self._remote:
            if isinstance(create_env_fn, EnvBase):
                env = as_population_env(create_env_fn, self.num_agents, name="create_env_fn")
            else:
                env = population_env_factory(create_env_fn, self.num_agents)
                self._owned_envs.append(env)
            self._check_frames(frames_per_batch, env.batch_size.numel())
            self.env_batch_size = env.batch_size
            self._collector: BaseCollector = Collector(
                env,
                policy,
                frames_per_batch=frames_per_batch,
                total_frames=total_frames,
                split_trajs=False,
                exploration_type=exploration_type,
                **collector_kwargs,
            )
        else:
            factories = self._worker_factories(create_env_fn)
            probe = factories[0]()
            self._owned_envs.append(probe)
            self._check_frames(frames_per_batch, num_workers * probe.batch_size.numel())
            self.env_batch_size = probe.batch_size
            if eval_env is None:
                self._eval_env = probe
            if self.backend == "ray":
                self._collector = self._ray_collector(
                    factories, policy, frames_per_batch, total_frames, exploration_type, collector_kwargs
                )
                return
            if (
                "weight_sync_schemes" not in collector_kwargs
            ):  # workers see new weights at update_policy_weights_
                collector_kwargs = {
                    **collector_kwargs,
                    "weight_sync_schemes": {"policy": SharedMemWeightSyncScheme(atomic=True)},
                }
            self._collector = MultiSyncCollector(
                factories,
                policy,
                frames_per_batch=frames_per_batch,
                total_frames=total_frames,
                split_trajs=False,
                cat_results="stack",
                exploration_type=exploration_type,
                **collector_kwargs,
            )

    def _worker_factories(self, create_env_fn: Any) -> list[Callable[[], EnvBase]]:
        """One picklable population-env factory per worker: the same callable for all, or one each."""
        fns = (
            list(create_env_fn)
            if isinstance(create_env_fn, list | tuple)
            else [create_env_fn] * self.num_workers
        )
        if len(fns) != self.num_workers or any(isinstance(f, EnvBase) or not callable(f) for f in fns):
            raise ValueError(
                "create_env_fn: with num_workers > 1 it must be a picklable callable returning an environment "
                f"(each worker builds its own), or a list of {self.num_workers} of them, one per worker; got "
                f"{type(create_env_fn).__name__}."
            )
        return [functools.partial(population_env_factory, fn, self.num_agents) for fn in fns]

    def _ray_collector(
        self,
        factories: list[Callable[[], EnvBase]],
        policy: TensorDictModuleBase,
        frames_per_batch: int,
        total_frames: int,
        exploration_type: ExplorationType,
        collector_kwargs: dict[str, Any],
    ) -> BaseCollector:
        """TorchRL's RayCollector over one Ray actor per worker, joined in sync (one batch from each, stacked)."""
        try:
            from torchrl.collectors.distributed import RayCollector
        except ImportError as error:  # pragma: no cover - ray is in the test extra
            raise ValueError("backend='ray' needs ray: pip install 'torchrl-htse[ray]'") from error
        if self._ray_address is not None:
            init = {"address": self._ray_address}
        else:
            init = {
                "num_cpus": max(2, math.ceil(self.num_workers * self._worker_cpus)),
                "include_dashboard": False,
            }
        collector = RayCollector(
            factories,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames if total_frames > 0 else sys.maxsize,  # its loop takes -1 as "none"
            sync=True,
            split_trajs=False,
            exploration_type=exploration_type,
            collector_kwargs=dict(collector_kwargs),
            ray_init_config=init,
            remote_configs={"num_cpus": self._worker_cpus},
        )
        collector.update_policy_weights_(policy)  # the remote copies start from these weights
        return collector

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _check_frames(frames_per_batch: int, num_envs: int) -> None:
        if (
            not isinstance(frames_per_batch, int)
            or frames_per_batch < num_envs
            or frames_per_batch % num_envs
        ):
            raise ValueError(
                f"frames_per_batch: expected a positive multiple of the number of environments "
                f"({num_envs}), got {frames_per_batch!r}."
            )

    # ------------------------------------------------------------------ iteration
    def __iter__(self) -> Iterator[TensorDictBase]:
        try:
            yield from self.iterator()
        except Exception:
            self.shutdown()
            raise

    def iterator(self) -> Iterator[TensorDictBase]:
        """Yields batches of shape ``[N, E, T]`` (``[N, max_trajs, max_len]`` with ``split_trajs``).

        TorchRL's collector sets torch's thread count back to its own default when a finite loop ends;
        the caller's setting (one thread beside the physics, see above) is restored here, so work after
        the loop (e.g. fitting a model) does not slow down.
        """
        if self.closed:
            raise RuntimeError("PopulationCollector: it was shut down; make a new one to collect again")
        threads = torch.get_num_threads()
        try:
            for data in self._collector:
                data = self._to_population_layout(data, workers=self._remote)
                if self.split_trajs:
                    data = self._split(data)
                yield data
        finally:
            torch.set_num_threads(threads)

    def _to_population_layout(self, data: TensorDictBase, *, workers: bool) -> TensorDictBase:
        """[N, T] / [N, E, T] / [W, N, (E,) T] -> [N, E, T] with an agent-index entry."""
        if data._has_names():
            data.names = None
        if workers:  # [W, N, E_w, T] -> [N, W * E_w, T]
            if data.batch_dims == 3:
                data = data.unsqueeze(2)
            data = data.transpose(0, 1).contiguous()
            data = data.reshape(self.num_agents, -1, data.batch_size[-1])
        elif data.batch_dims == 2:
            data = data.unsqueeze(1)
        n, e, t = data.batch_size
        index = torch.arange(n, device=data.device).view(n, 1, 1).expand(n, e, t)
        data.set(self.agent_key, index.clone())
        data.refine_names(None, None, "time")
        return data

    def _split(self, data: TensorDictBase) -> TensorDictBase:
        data.names = None
        per_agent = [split_trajectories(data[i], trajectory_key=TRAJ_IDS) for i in range(self.num_agents)]
        max_trajs = max(td.batch_size[0] for td in per_agent)
        max_len = max(td.batch_size[1] for td in per_agent)
        padded = [
            pad(td, [0, max_trajs - td.batch_size[0], 0, max_len - td.batch_size[1]]) for td in per_agent
        ]
        out = torch.stack(padded, 0)
        # Padding rows belong to no trajectory; give them the agent index anyway for flat buffers.
        n = self.num_agents
        out.set(self.agent_key, torch.arange(n).view(n, 1, 1).expand(out.batch_size).clone())
        return out

    def __len__(self) -> int:
        if self.total_frames > 0:
            return math.ceil(self.total_frames / self.requested_frames_per_batch)
        raise RuntimeError("Non-terminating collectors do not have a length")

    # ------------------------------------------------------------------ TorchRL collector API
    def update_policy_weights_(self, *args: Any, **kwargs: Any) -> None:
        """Pushes the policy's current weights to the collecting policy (worker processes too).

        Takes the arguments of TorchRL's ``update_policy_weights_``; without any, the weights are
        read from the ``policy`` given at construction. Call it after every optimiser step.
        """
        self._collector.update_policy_weights_(*args, **kwargs)

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seeds the collecting environments (see TorchRL's ``Collector.set_seed``)."""
        return self._collector.set_seed(seed, static_seed=static_seed)

    def state_dict(self) -> OrderedDict:
        """The inner TorchRL collector's state dict (policy weights, frame counts), and where the rollout stands.

        When the environment can snapshot its simulation (``simulation_state``, as the MuJoCo tasks do) and
        collection runs in this process, the state also holds that snapshot and the collector's current
        step (observations mid-episode), so that a collector loaded from it yields exactly the batches this
        one would have; otherwise loading it starts fresh episodes.
        """
        state = self._collector.state_dict()
        if isinstance(state, list):  # Ray workers: one state per worker
            return state
        env = self._simulation_env()
        carrier = getattr(self._collector, "_carrier", None)
        if env is not None and carrier is not None:
            state["carrier"] = carrier.clone()
            state["simulation"] = env.simulation_state()
        return state

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        """Loads a state dict written by :meth:`state_dict`."""
        if isinstance(state_dict, list):  # Ray workers: one state per worker
            self._collector.load_state_dict(state_dict)
            return
        state_dict = OrderedDict(state_dict)
        carrier, simulation = state_dict.pop("carrier", None), state_dict.pop("simulation", None)
        self._collector.load_state_dict(state_dict)
        env = self._simulation_env()
        if env is not None and carrier is not None and simulation is not None:
            env.load_simulation_state(simulation)
            self._collector._carrier = carrier.clone()

    def _simulation_env(self) -> EnvBase | None:
        """The in-process environment, if it can snapshot its simulation."""
        if self._remote:
            return None
        env = self._collector.env
        env = getattr(env, "base_env", env)
        return env if hasattr(env, "simulation_state") else None

    def shutdown(
        self, timeout: float | None = None, close_env: bool = True, raise_on_error: bool = True
    ) -> None:
        """Stops the workers and closes the environments this collector made."""
        if self.closed:
            return
        self.closed = True
        threads = torch.get_num_threads()  # TorchRL raises it when workers or a ParallelEnv close
        if self.backend == "ray":  # its remote actors own their environments; the local cluster stays up
            self._collector.shutdown(timeout=timeout)
        else:
            self._collector.shutdown(timeout=timeout, close_env=close_env, raise_on_error=raise_on_error)
        if close_env:
            for env in self._owned_envs:
                if not env.is_closed:
                    env.close()
        torch.set_num_threads(threads)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_agents={self.num_agents}, env_batch_size={list(self.env_batch_size)}, "
            f"num_workers={self.num_workers}, frames_per_batch={self.frames_per_batch}, "
            f"total_frames={self.total_frames})"
        )

    @property
    def inner_collector(self) -> BaseCollector:
        """The TorchRL collector doing the work (a ``Collector`` or a ``MultiSyncCollector``)."""
        return self._collector

    # ------------------------------------------------------------------ per-agent operations
    def get_agent(self, agent: int) -> TensorDictBase:
        """Returns a copy of agent ``agent``'s parameters (see :meth:`PopulationModule.get_agent`)."""
        return self.population.get_agent(agent)

    def set_agent(self, agent: int, source: nn.Module | TensorDictBase) -> None:
        """Overwrites agent ``agent``'s parameters with ``source``'s and pushes them to the workers.

        Args:
            agent: index in ``[0, N)``.
            source: a module of the population's architecture (or one containing it), or a
                tensordict from :meth:`get_agent`.
        """
        self.population.set_agent(agent, source)
        self.update_policy_weights_()

    def reset_agent(self, agent: int) -> None:
        """Re-initialises agent ``agent``'s parameters and pushes them to the workers."""
        self.population.reset_agent(agent)
        self.update_policy_weights_()

    @property
    def eval_env(self) -> EnvBase:
        """The environment :meth:`evaluate` runs on (made on first use)."""
        if self._eval_env is None:
            source = self._eval_env_arg
            if source is None:
                if isinstance(self._create_env_fn, EnvBase):
                    raise ValueError(
                        "eval_env: required when create_env_fn is an environment instance (evaluating "
                        "on the collecting environment would break its running trajectories)."
                    )
                source = self._create_env_fn
            env = source if isinstance(source, EnvBase) else source()
            env = as_population_env(env, self.num_agents, name="eval_env")
            if not isinstance(source, EnvBase):
                self._owned_envs.append(env)
            self._eval_env = env
        return self._eval_env

    @torch.no_grad()
    def evaluate(
        self,
        num_steps: int | None = None,
        *,
        seed: int | None = None,
        one_episode: bool = True,
    ) -> TensorDictBase:
        """Rolls every agent out with its deterministic (mean) action and returns the trajectories.

        The rollout runs on :attr:`eval_env` with the policy's current weights, under
        ``ExplorationType.DETERMINISTIC``; the collecting environments are not touched. With the
        same ``seed`` (and an environment whose reset depends only on it) two calls return the same
        trajectories.

        Args:
            num_steps: the most steps per rollout; defaults to ``eval_steps``, then the environment's ``max_steps``.

        Keyword Args:
            seed: seeds the evaluation environment before its reset.
            one_episode: if ``True`` (default), every environment plays one episode: the rollout
                stops once all are done (or after ``num_steps``), and an environment that finished
                earlier repeats its last transition, marked invalid in ``("collector", "mask")``.
                If ``False``, exactly ``num_steps`` steps, with automatic resets.

        Returns:
            A tensordict of shape ``[N, E', T]`` (``T <= num_steps``) with an ``"agent"`` entry and a
            ``("collector", "mask")`` entry that is ``True`` on the steps of the first episode.

        Raises:
            ValueError: if ``num_steps`` is missing (no ``eval_steps`` and the env has no ``max_steps``) or not
                positive.

        Examples:
            >>> from torch import nn
            >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
            >>> from torchrl_htse.collectors import PopulationCollector
            >>> from torchrl_htse.modules import make_population_actor
            >>> from torchrl_htse.envs import PointEnv
            >>> net = lambda: TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()),
            ...                                ["observation"], ["loc", "scale"])
            >>> actor = make_population_actor([net(), net()], PointEnv(1).action_spec_unbatched)
            >>> collector = PopulationCollector(PointEnv((2, 8)), actor, frames_per_batch=16,
            ...                                 eval_env=PointEnv((2, 1)))
            >>> trajectories = collector.evaluate(seed=0)  # one 200-step episode per agent
            >>> trajectories["next", "position"].shape, trajectories["collector", "mask"].shape
            (torch.Size([2, 1, 200, 2]), torch.Size([2, 1, 200]))
            >>> collector.shutdown()
        """
        env = self.eval_env
        if num_steps is None:
            num_steps = self.eval_steps if self.eval_steps is not None else static_max_steps(env)
        if not isinstance(num_steps, int) or isinstance(num_steps, bool) or num_steps < 1:
            raise ValueError(
                f"num_steps: expected a positive integer (give the collector eval_steps, or an evaluation "
                f"env with max_steps, to default to), got {num_steps!r}."
            )
        if seed is not None:
            env.set_seed(seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(num_steps, self.policy, break_when_all_done=one_episode, auto_reset=True)
        out = self._to_population_layout(rollout, workers=False)
        done = out.get(("next", "done")).reshape(out.batch_size)
        if one_episode:  # valid up to and including the first done
            mask = (done.long().cumsum(-1) - done.long()) == 0
        else:
            mask = torch.ones_like(done)
        out.set(MASK, mask)
        return out
