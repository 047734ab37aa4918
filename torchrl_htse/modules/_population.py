"""N copies of a deterministic TensorDict module with stacked parameters, called once per step.

The population is a batch dimension: the parameters of the N agents are stacked along a leading
dimension (:meth:`tensordict.TensorDict.from_modules`) and one call runs all of them, agent ``i`` on
entry ``i`` of the input's leading batch dimension: batched matrix products for chains of linear
layers and elementwise modules (:func:`~torchrl_htse.modules._stacked.compile_stacked`), one
:func:`torch.vmap` call for any other network. Only deterministic networks
are vmapped (the one that outputs ``loc``/``scale``, or a critic): sampling happens outside, in a
:class:`~torchrl.modules.ProbabilisticActor`, because vmapping a sampling actor fails with
``randomness="different"`` and gives every agent the same noise with ``randomness="same"``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Composite, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_htse._keys import ACTION, ACTION_LOG_PROB
from torchrl_htse._validation import check_positive_int
from torchrl_htse.modules._replay_scored_actor import ReplayScoredActor, tanh_normal_kwargs
from torchrl_htse.modules._stacked import StackedPlan, compile_stacked

__all__ = ["PopulationModule", "make_population_actor"]


class PopulationModule(TensorDictModuleBase):
    """Runs N agents' copies of a deterministic TensorDict module in one vectorised call.

    Agent ``i`` reads and writes entry ``i`` of the input's leading batch dimension, so an input of
    batch size ``[N, E]`` (E environments per agent), ``[N, B]`` (a minibatch per agent) or
    ``[N, E, T]`` (a collected batch) is processed in a single call: batched matrix products over
    the stacked weights when the module is a chain of ``nn.Linear`` layers and elementwise modules
    (see :attr:`stacked_plan`), else one :func:`torch.vmap` call. The N sets of
    parameters and buffers live in :attr:`params`, a :class:`~tensordict.nn.TensorDictParams` of
    batch size ``[N]``; their gradients are stacked the same way, so one optimiser step updates all
    agents and agent ``i``'s loss only reaches ``params[i]``.

    Per-agent operations, used by the meta controller when it mutates an agent:
    :meth:`get_agent`, :meth:`set_agent`, :meth:`reset_agent` and :meth:`agent_module`.

    Args:
        modules: one module per agent, all of the same architecture (same parameter names and
            shapes). Their current values become the agents' initial parameters; the modules
            themselves are not used afterwards. The first one also serves as the template that the
            vmapped call loads each agent's parameters into.

    Raises:
        ValueError: if ``modules`` is empty or the modules do not share one architecture.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> _ = torch.manual_seed(0)
        >>> nets = [TensorDictModule(nn.Linear(3, 2), ["observation"], ["loc"]) for _ in range(4)]
        >>> population = PopulationModule(nets)
        >>> population.num_agents, population.params.batch_size
        (4, torch.Size([4]))
        >>> td = TensorDict(observation=torch.randn(4, 5, 3), batch_size=[4, 5])  # [N, E]
        >>> population(td)["loc"].shape
        torch.Size([4, 5, 2])
        >>> bool(torch.allclose(td["loc"][2], nets[2](td[2].clone())["loc"]))  # agent 2 = module 2
        True
    """

    def __init__(self, modules: Sequence[TensorDictModuleBase]) -> None:
        super().__init__()
        modules = list(modules)
        if not modules:
            raise ValueError("modules: expected at least one module (one per agent), got an empty sequence.")
        for k, module in enumerate(modules):
            if not isinstance(module, TensorDictModuleBase):
                raise ValueError(
                    f"modules[{k}]: expected a TensorDictModuleBase (e.g. a TensorDictModule), "
                    f"got {type(module).__name__}."
                )
        reference = _structure(TensorDict.from_module(modules[0]))
        for k, module in enumerate(modules[1:], start=1):
            if _structure(TensorDict.from_module(module)) != reference:
                raise ValueError(
                    f"modules[{k}]: its parameters differ in names or shapes from modules[0]; "
                    "all agents must share one architecture."
                )
        self.in_keys = list(modules[0].in_keys)
        self.out_keys = list(modules[0].out_keys)
        self.params = TensorDict.from_modules(*modules, as_module=True)
        # The template is kept out of the registered submodules so that its own parameters do not
        # show up in .parameters() (the optimiser must only see the stacked ones).
        self.__dict__["_template"] = copy.deepcopy(modules[0])
        self.__dict__["_plan"] = compile_stacked(self._template, self.params)

    @classmethod
    def from_factory(cls, factory: Callable[[], TensorDictModuleBase], num_agents: int) -> PopulationModule:
        """Builds a population of ``num_agents`` freshly initialised modules made by ``factory``.

        Args:
            factory: a callable returning a new module (with fresh random parameters) per call.
            num_agents: the population size N, at least 1.

        Raises:
            ValueError: if ``num_agents`` is not a positive integer.

        Examples:
            >>> from torch import nn
            >>> from tensordict.nn import TensorDictModule
            >>> population = PopulationModule.from_factory(
            ...     lambda: TensorDictModule(nn.Linear(3, 1), ["observation"], ["state_value"]), 10
            ... )
            >>> population.params["module", "weight"].shape
            torch.Size([10, 1, 3])
        """
        check_positive_int("num_agents", num_agents)
        return cls([factory() for _ in range(num_agents)])

    @property
    def num_agents(self) -> int:
        """The population size N (the leading dimension of :attr:`params`)."""
        return self.params.batch_size[0]

    @property
    def template(self) -> TensorDictModuleBase:
        """The single-agent module the stacked parameters are loaded into (its own values are unused)."""
        return self._template

    @property
    def stacked_plan(self) -> StackedPlan | None:
        """The module as batched matrix products over :attr:`params`, or None (then calls are vmapped).

        ``plan(self.params, *inputs)`` takes one ``[N, M, F]`` tensor per in_key and returns one
        ``[N, M, F']`` tensor per out_key: what :meth:`forward` computes, on plain tensors.
        """
        return self._plan

    def _call_agent(self, params: TensorDictBase, tensordict: TensorDictBase) -> TensorDictBase:
        with params.to_module(self._template):
            return self._template(tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs every agent on its slice of ``tensordict`` and writes the out_keys in place.

        Args:
            tensordict: a tensordict whose leading batch dimension has size N.

        Returns:
            ``tensordict``, updated with the out_keys.

        Raises:
            ValueError: if the leading batch dimension is missing or is not N.
        """
        if tensordict.batch_dims < 1 or tensordict.batch_size[0] != self.num_agents:
            raise ValueError(
                f"tensordict: expected a leading agent dimension of size num_agents={self.num_agents}, "
                f"got batch_size={list(tensordict.batch_size)}. Lay the data out as [N, ...] "
                "(agent first), e.g. an environment of batch size [N, E]."
            )
        if self._plan is not None and self._stacked_forward(tensordict):
            return tensordict
        inputs = tensordict.select(*self.in_keys, strict=True)
        if inputs._has_names():
            inputs.names = None  # vmap does not accept named dimensions; this is a shallow copy
        if self.num_agents == 1:  # no vmap needed (saves its per-call overhead)
            outputs = self._call_agent(self.params[0], inputs[0]).unsqueeze(0)
        else:
            outputs = torch.vmap(self._call_agent, (0, 0))(self.params, inputs)
        for key in self.out_keys:
            tensordict.set(key, outputs.get(key))
        return tensordict

    def _stacked_forward(self, tensordict: TensorDictBase) -> bool:
        """Runs :attr:`stacked_plan` if every input is ``[N, *batch, F]``; False leaves it to vmap."""
        batch = tensordict.batch_size
        inputs = [tensordict.get(key) for key in self.in_keys]
        if any(x.dim() != len(batch) + 1 for x in inputs):
            return False
        n = self.num_agents
        outputs = self._plan(self.params, *(x.reshape(n, -1, x.shape[-1]) for x in inputs))
        for key, value in zip(self.out_keys, outputs, strict=True):
            tensordict.set(key, value.reshape(*batch, value.shape[-1]))
        return True

    # ----------------------------------------------------------------- per-agent operations
    def _check_index(self, agent: int) -> int:
        if not isinstance(agent, int) or isinstance(agent, bool) or not 0 <= agent < self.num_agents:
            raise ValueError(f"agent: expected an integer in [0, {self.num_agents}), got {agent!r}.")
        return agent

    def get_agent(self, agent: int) -> TensorDict:
        """Returns a detached copy of agent ``agent``'s parameters and buffers.

        The result has the structure of :meth:`~tensordict.TensorDict.from_module` applied to one
        template module, so it can be written back with :meth:`set_agent` or loaded into a module
        with :meth:`~tensordict.TensorDict.to_module`.

        Raises:
            ValueError: if ``agent`` is not in ``[0, N)``.
        """
        self._check_index(agent)
        return self.params.data[agent].clone()

    @torch.no_grad()
    def set_agent(self, agent: int, source: nn.Module | TensorDictBase) -> None:
        """Overwrites agent ``agent``'s parameters (in place) with those of ``source``.

        Other agents are untouched, and so is the storage of :attr:`params`: optimisers and
        collectors holding these parameters see the new values without being rebuilt.

        Args:
            agent: the index of the agent to overwrite, in ``[0, N)``.
            source: a module of the same architecture as the template, a module that contains one
                as a submodule (e.g. a single-agent :class:`~torchrl.modules.ProbabilisticActor`
                around such a network), or a tensordict of parameters as returned by
                :meth:`get_agent`.

        Raises:
            ValueError: if ``agent`` is out of range or ``source`` has no parameters matching the
                template's names and shapes.
        """
        self._check_index(agent)
        values = self._match(source)
        self.params.data[agent].update_(values)

    @torch.no_grad()
    def reset_agent(self, agent: int) -> None:
        """Re-initialises agent ``agent``'s parameters with fresh random values.

        Every submodule of a copy of the template that has a ``reset_parameters`` method is reset
        (PyTorch's default initialisation, drawn from the global RNG). Buffers (e.g. a fixed latent
        ``z`` or normalisation statistics) keep the agent's own values. For a custom
        initialisation use ``set_agent(agent, make_module())`` instead.

        Raises:
            ValueError: if ``agent`` is not in ``[0, N)``.
        """
        self._check_index(agent)
        fresh = copy.deepcopy(self._template)
        for module in fresh.modules():
            if hasattr(module, "reset_parameters"):
                module.reset_parameters()
        values = TensorDict.from_module(fresh)
        target = self.params.data[agent]
        for name, _ in fresh.named_parameters():
            key = tuple(name.split("."))
            target.get(key).copy_(values.get(key))

    def agent_module(self, agent: int) -> TensorDictModuleBase:
        """Returns a standalone single-agent module holding a copy of agent ``agent``'s parameters.

        Raises:
            ValueError: if ``agent`` is not in ``[0, N)``.
        """
        self._check_index(agent)
        module = copy.deepcopy(self._template)
        with torch.no_grad():
            TensorDict.from_module(module).update_(self.get_agent(agent))
        return module

    def _match(self, source: nn.Module | TensorDictBase) -> TensorDictBase:
        expected = _structure(self.params.data[0])
        if isinstance(source, TensorDictBase):
            candidates = [source]
        elif isinstance(source, nn.Module):
            candidates = [TensorDict.from_module(m) for m in source.modules()]
        else:
            raise ValueError(
                f"source: expected an nn.Module or a TensorDict of parameters, got {type(source).__name__}."
            )
        for candidate in candidates:
            if _structure(candidate) == expected:
                return candidate.data if hasattr(candidate, "data") else candidate
        raise ValueError(
            "source: no parameters matching the population's architecture were found; expected "
            f"entries {sorted(expected)} (name: shape)."
        )


def _structure(params: TensorDictBase) -> dict:
    """Maps each (nested) parameter name of ``params`` to its shape (without batch dims)."""
    batch = params.batch_dims
    return {
        key: tuple(value.shape[batch:]) for key, value in params.items(include_nested=True, leaves_only=True)
    }


def make_population_actor(
    nets: PopulationModule | Sequence[TensorDictModuleBase],
    action_spec: TensorSpec,
    *,
    distribution_class: type = TanhNormal,
    distribution_kwargs: dict | None = None,
    return_log_prob: bool = True,
    log_prob_key: str = ACTION_LOG_PROB,
) -> ProbabilisticActor:
    """Wraps N loc/scale networks into one sampling actor for the whole population.

    The networks are vmapped (:class:`PopulationModule`); the distribution is built and sampled
    outside the vmap, once per step for all agents, with independent noise per agent and
    environment.

    Args:
        nets: a :class:`PopulationModule`, or one loc/scale network per agent (each a TensorDict
            module writing ``"loc"`` and ``"scale"``).
        action_spec: the bounded action spec of one environment (e.g.
            ``env.full_action_spec_unbatched`` or ``env.action_spec_unbatched``).

    Keyword Args:
        distribution_class: defaults to :class:`~torchrl.modules.TanhNormal`.
        distribution_kwargs: defaults to :func:`~torchrl_htse.modules.tanh_normal_kwargs` with
            ``low``/``high`` read from ``action_spec`` (a TanhNormal with a bounded location).
        return_log_prob: write the log-probability of sampled actions (PPO needs it).
        log_prob_key: where to write it.

    Raises:
        ValueError: if the networks do not write ``"loc"`` and ``"scale"``.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl.data import Bounded
        >>> def make_net():
        ...     net = nn.Sequential(nn.Linear(6, 4), NormalParamExtractor())
        ...     return TensorDictModule(net, ["observation"], ["loc", "scale"])
        >>> actor = make_population_actor([make_net() for _ in range(3)], Bounded(-1.0, 1.0, (2,)))
        >>> td = actor(TensorDict(observation=torch.randn(3, 8, 6), batch_size=[3, 8]))
        >>> td["action"].shape, td["action_log_prob"].shape
        (torch.Size([3, 8, 2]), torch.Size([3, 8]))
    """
    population = nets if isinstance(nets, PopulationModule) else PopulationModule(nets)
    if not {"loc", "scale"} <= set(population.out_keys):
        raise ValueError(
            f"nets: expected networks writing 'loc' and 'scale', got out_keys={population.out_keys}."
        )
    if distribution_kwargs is None:
        leaf = action_spec[ACTION] if isinstance(action_spec, Composite) else action_spec
        space = getattr(leaf, "space", None)
        bounded = space is not None and hasattr(space, "low")
        distribution_kwargs = (
            tanh_normal_kwargs(space.low, space.high) if bounded else tanh_normal_kwargs(-1.0, 1.0)
        )
    return ReplayScoredActor(
        population,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=distribution_class,
        distribution_kwargs=distribution_kwargs,
        return_log_prob=return_log_prob,
        log_prob_key=log_prob_key,
    )


def find_population_module(module: object, *, name: str = "module") -> PopulationModule:
    """The one :class:`PopulationModule` in ``module`` (``module`` itself if it is one).

    Collectors, learners and losses act on the stacked agents of a population actor or critic; this
    finds them, and fails naming ``name`` unless there is exactly one.

    Raises:
        ValueError: if ``module`` is not a module holding exactly one PopulationModule.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> net = lambda: TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()),
        ...                                ["observation"], ["loc", "scale"])
        >>> actor = make_population_actor([net(), net()], Bounded(-1.0, 1.0, (2,)))
        >>> find_population_module(actor, name="policy").num_agents
        2
    """
    if isinstance(module, PopulationModule):
        return module
    found = (
        [m for m in module.modules() if isinstance(m, PopulationModule)]
        if isinstance(module, nn.Module)
        else []
    )
    if len(found) != 1:
        raise ValueError(
            f"{name}: expected a PopulationModule or a module containing exactly one (the stacked agents, "
            f"e.g. from make_population_actor), found {len(found)} in {type(module).__name__}."
        )
    return found[0]
